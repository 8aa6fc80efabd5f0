//! SISO discrete-time transfer functions in `z` (descending powers).
//!
//! Two forms are kept as given: coefficients `num(z)/den(z)`, or factored
//! `gain * prod(z - z_i) / prod(z - p_i)`. The factored form is realised as
//! a cascade of first- and second-order sections whose state matrices hold
//! the poles exactly (a real pole `p` as `[p]`, a complex pair `s +- jw` as
//! the rotation block `[[s, -w], [w, s]]`), which avoids the ill-conditioning
//! of expanded polynomials with clustered poles (the printer's `(z-1)^2 z^3`).
use crate::error::{KilcError, Result};
use crate::model::statespace::eigenvalues_row_major;
use crate::model::StateSpace;
use faer::c64;

/// A proper discrete-time transfer function `num(z)/den(z)`.
#[derive(Debug, Clone)]
pub struct TransferFunction {
    form: Form,
}

#[derive(Debug, Clone)]
enum Form {
    /// `num` without leading zeros (empty for the zero function), `den` monic.
    Poly { num: Vec<f64>, den: Vec<f64> },
    /// Real values and complex values with `im > 0` (each standing for a conjugate pair).
    Zpk { zeros: Roots, poles: Roots, gain: f64 },
}

/// Roots split into real ones and the upper halves of conjugate pairs.
#[derive(Debug, Clone)]
struct Roots {
    real: Vec<f64>,
    pairs: Vec<c64>,
}

impl Roots {
    fn from_values(values: &[c64], what: &str) -> Result<Roots> {
        let mut real = Vec::new();
        let mut upper = Vec::new();
        let mut lower = Vec::new();
        for v in values {
            if !v.re.is_finite() || !v.im.is_finite() {
                return Err(KilcError::input("", format!("{what} {} is not finite", fmt_c(*v))));
            }
            if v.im == 0.0 {
                real.push(v.re);
            } else if v.im > 0.0 {
                upper.push(*v);
            } else {
                lower.push(*v);
            }
        }
        for u in &upper {
            let tol = 1e-12 * u.norm();
            match lower.iter().position(|l| (l.re - u.re).abs() <= tol && (l.im + u.im).abs() <= tol) {
                Some(k) => {
                    lower.swap_remove(k);
                }
                None => {
                    return Err(KilcError::input("", format!("complex {what} {} has no conjugate {}", fmt_c(*u), fmt_c(u.conj()))));
                }
            }
        }
        if let Some(l) = lower.first() {
            return Err(KilcError::input("", format!("complex {what} {} has no conjugate {}", fmt_c(*l), fmt_c(l.conj()))));
        }
        Ok(Roots { real, pairs: upper })
    }

    fn count(&self) -> usize {
        self.real.len() + 2 * self.pairs.len()
    }

    fn values(&self) -> Vec<c64> {
        let mut v: Vec<c64> = self.real.iter().map(|&r| c64::new(r, 0.0)).collect();
        for p in &self.pairs {
            v.push(*p);
            v.push(p.conj());
        }
        v
    }

    /// Monic polynomial `prod(z - r)`, descending powers.
    fn poly(&self) -> Vec<f64> {
        let mut p = vec![1.0];
        for &r in &self.real {
            p = poly_mul(&p, &[1.0, -r]);
        }
        for q in &self.pairs {
            p = poly_mul(&p, &[1.0, -2.0 * q.re, q.re * q.re + q.im * q.im]);
        }
        p
    }
}

/// Check that every complex value in `values` has its conjugate (`what`: "zero" or "pole").
pub(crate) fn check_conjugates(values: &[c64], what: &str) -> Result<()> {
    Roots::from_values(values, what).map(|_| ())
}

/// Format a complex value as `re+imj`.
pub(crate) fn fmt_c(v: c64) -> String {
    if v.im >= 0.0 {
        format!("{}+{}j", v.re, v.im)
    } else {
        format!("{}-{}j", v.re, -v.im)
    }
}

fn poly_mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut r = vec![0.0; a.len() + b.len() - 1];
    for (i, &x) in a.iter().enumerate() {
        for (j, &y) in b.iter().enumerate() {
            r[i + j] += x * y;
        }
    }
    r
}

/// Roots of a polynomial (descending powers, non-zero leading coefficient) as companion eigenvalues.
fn roots(p: &[f64]) -> Vec<c64> {
    let n = p.len().saturating_sub(1);
    let mut a = vec![0.0; n * n];
    for j in 0..n {
        a[j] = -p[j + 1] / p[0];
    }
    for i in 1..n {
        a[i * n + i - 1] = 1.0;
    }
    eigenvalues_row_major(n, &a)
}

impl TransferFunction {
    /// From coefficients in descending powers of z. Errors (message only, the caller adds the location):
    /// empty, non-finite, zero leading denominator coefficient, deg num > deg den (not proper).
    /// Leading zeros of the numerator are dropped; the denominator is made monic.
    pub fn from_num_den(num: Vec<f64>, den: Vec<f64>) -> Result<Self> {
        for (name, c) in [("numerator", &num), ("denominator", &den)] {
            if c.is_empty() {
                return Err(KilcError::input("", format!("{name} has no coefficients")));
            }
            if let Some(k) = c.iter().position(|x| !x.is_finite()) {
                return Err(KilcError::input("", format!("{name} coefficient {k} is not finite")));
            }
        }
        let d0 = den[0];
        if d0 == 0.0 {
            return Err(KilcError::input("", "leading denominator coefficient is zero"));
        }
        let first = num.iter().position(|&x| x != 0.0).unwrap_or(num.len());
        let num: Vec<f64> = num[first..].iter().map(|x| x / d0).collect();
        if num.len() > den.len() {
            return Err(KilcError::input(
                "",
                format!("not proper: numerator degree {} exceeds denominator degree {}", num.len() - 1, den.len() - 1),
            ));
        }
        let den: Vec<f64> = den.iter().map(|x| x / d0).collect();
        Ok(TransferFunction { form: Form::Poly { num, den } })
    }

    /// From zeros, poles (complex values; conjugate pairs required) and gain:
    /// `gain * prod(z - z_i) / prod(z - p_i)`.
    pub fn from_zpk(zeros: Vec<c64>, poles: Vec<c64>, gain: f64) -> Result<Self> {
        if !gain.is_finite() {
            return Err(KilcError::input("", format!("gain {gain} is not finite")));
        }
        let zeros = Roots::from_values(&zeros, "zero")?;
        let poles = Roots::from_values(&poles, "pole")?;
        if zeros.count() > poles.count() {
            return Err(KilcError::input("", format!("not proper: {} zeros but only {} poles", zeros.count(), poles.count())));
        }
        Ok(TransferFunction { form: Form::Zpk { zeros, poles, gain } })
    }

    /// Numerator coefficients, descending powers (empty for the zero function).
    pub fn num(&self) -> Vec<f64> {
        match &self.form {
            Form::Poly { num, .. } => num.clone(),
            Form::Zpk { zeros, gain, .. } if *gain != 0.0 => zeros.poly().iter().map(|c| c * gain).collect(),
            Form::Zpk { .. } => Vec::new(),
        }
    }

    /// Denominator coefficients, descending powers, leading coefficient 1.
    pub fn den(&self) -> Vec<f64> {
        match &self.form {
            Form::Poly { den, .. } => den.clone(),
            Form::Zpk { poles, .. } => poles.poly(),
        }
    }

    /// Zeros (roots of the numerator).
    pub fn zeros(&self) -> Vec<c64> {
        match &self.form {
            Form::Poly { num, .. } => roots(num),
            Form::Zpk { zeros, gain, .. } if *gain != 0.0 => zeros.values(),
            Form::Zpk { .. } => Vec::new(),
        }
    }

    /// Poles (roots of the denominator).
    pub fn poles(&self) -> Vec<c64> {
        match &self.form {
            Form::Poly { den, .. } => roots(den),
            Form::Zpk { poles, .. } => poles.values(),
        }
    }

    /// deg den - deg num.
    pub fn relative_degree(&self) -> usize {
        match &self.form {
            Form::Poly { num, den } => den.len() - num.len().max(1),
            Form::Zpk { zeros, poles, gain } if *gain != 0.0 => poles.count() - zeros.count(),
            Form::Zpk { poles, .. } => poles.count(),
        }
    }

    /// The value at `z = infinity` (the feedthrough `D` of every realisation).
    pub fn feedthrough(&self) -> f64 {
        match &self.form {
            Form::Poly { num, den } if num.len() == den.len() => num[0],
            Form::Zpk { zeros, poles, gain } if zeros.count() == poles.count() => *gain,
            _ => 0.0,
        }
    }

    /// This transfer function times a constant gain.
    pub fn scaled(&self, gain: f64) -> Self {
        let form = match &self.form {
            Form::Poly { num, den } => {
                let mut num: Vec<f64> = num.iter().map(|c| c * gain).collect();
                if gain == 0.0 {
                    num.clear();
                }
                Form::Poly { num, den: den.clone() }
            }
            Form::Zpk { zeros, poles, gain: g } => Form::Zpk { zeros: zeros.clone(), poles: poles.clone(), gain: g * gain },
        };
        TransferFunction { form }
    }

    /// This transfer function times `z^-d`: a delay of `d` whole samples (d poles at z = 0).
    pub fn delayed(&self, d: usize) -> Self {
        let form = match &self.form {
            Form::Poly { num, den } => {
                let mut den = den.clone();
                den.extend(std::iter::repeat_n(0.0, d));
                Form::Poly { num: num.clone(), den }
            }
            Form::Zpk { zeros, poles, gain } => {
                let mut poles = poles.clone();
                poles.real.extend(std::iter::repeat_n(0.0, d));
                Form::Zpk { zeros: zeros.clone(), poles, gain: *gain }
            }
        };
        TransferFunction { form }
    }

    /// A well-conditioned state-space realisation (cascade of sections where factored).
    pub fn state_space(&self) -> StateSpace {
        match &self.form {
            Form::Poly { num, den } => controllable_form(num, den),
            Form::Zpk { zeros, poles, gain } => cascade(zeros, poles, *gain),
        }
    }
}

/// Controllable canonical form of `num/den` (`den` monic, `num` no longer than `den`).
fn controllable_form(num: &[f64], den: &[f64]) -> StateSpace {
    let n = den.len() - 1;
    let mut b_full = vec![0.0; n + 1 - num.len()];
    b_full.extend_from_slice(num);
    let d = b_full[0];
    let mut a = vec![0.0; n * n];
    for j in 0..n {
        a[j] = -den[j + 1];
    }
    for i in 1..n {
        a[i * n + i - 1] = 1.0;
    }
    let mut b = vec![0.0; n];
    if n > 0 {
        b[0] = 1.0;
    }
    let c = (0..n).map(|j| b_full[j + 1] - d * den[j + 1]).collect();
    StateSpace { n, a, b, c, d }
}

/// Poles of one cascade section.
#[derive(Debug, Clone, Copy)]
enum SecPoles {
    Real(f64),
    Pair(c64),
    TwoReal(f64, f64),
}

/// A section: its poles and the (monic) numerator factors assigned to it.
struct Section {
    poles: SecPoles,
    real_zeros: Vec<f64>,
    zero_pair: Option<c64>,
}

impl Section {
    fn free(&self) -> usize {
        let cap = if matches!(self.poles, SecPoles::Real(_)) { 1 } else { 2 };
        cap - self.real_zeros.len() - 2 * usize::from(self.zero_pair.is_some())
    }

    fn distance(&self, z: f64) -> f64 {
        match self.poles {
            SecPoles::Real(p) => (z - p).abs(),
            SecPoles::Pair(p) => (c64::new(z, 0.0) - p).norm(),
            SecPoles::TwoReal(p, q) => (z - p).abs().min((z - q).abs()),
        }
    }

    fn numerator(&self) -> Vec<f64> {
        let mut num = vec![1.0];
        if let Some(q) = self.zero_pair {
            num = poly_mul(&num, &[1.0, -2.0 * q.re, q.re * q.re + q.im * q.im]);
        }
        for &z in &self.real_zeros {
            num = poly_mul(&num, &[1.0, -z]);
        }
        num
    }

    /// Realisation with the poles held exactly in A and the numerator in C, D.
    fn realise(&self) -> StateSpace {
        let num = self.numerator();
        match self.poles {
            SecPoles::Real(p) => match num.len() {
                1 => StateSpace { n: 1, a: vec![p], b: vec![1.0], c: vec![1.0], d: 0.0 },
                // (z - z0)/(z - p) = 1 + (p - z0)/(z - p)
                _ => StateSpace { n: 1, a: vec![p], b: vec![1.0], c: vec![p + num[1]], d: 1.0 },
            },
            SecPoles::Pair(q) => {
                // A = [[s, -w], [w, s]], B = e1: C (zI - A)^-1 B = (c1 (z - s) + c2 w) / ((z - s)^2 + w^2)
                let (s, w) = (q.re, q.im);
                let (c1, c2, d) = match num.len() {
                    1 => (0.0, 1.0 / w, 0.0),
                    2 => (1.0, (num[1] + s) / w, 0.0),
                    _ => {
                        let c1 = num[1] + 2.0 * s;
                        (c1, (num[2] - (s * s + w * w) + c1 * s) / w, 1.0)
                    }
                };
                StateSpace { n: 2, a: vec![s, -w, w, s], b: vec![1.0, 0.0], c: vec![c1, c2], d }
            }
            SecPoles::TwoReal(p, q) => {
                // x1 = u/(z - p), x2 = x1/(z - q): y = d u + c1 x1 + c2 x2
                let (c1, c2, d) = match num.len() {
                    1 => (0.0, 1.0, 0.0),
                    2 => (1.0, num[1] + q, 0.0),
                    _ => {
                        let c1 = num[1] + p + q;
                        (c1, num[2] - p * q + c1 * q, 1.0)
                    }
                };
                StateSpace { n: 2, a: vec![p, 0.0, 1.0, q], b: vec![1.0, 0.0], c: vec![c1, c2], d }
            }
        }
    }
}

/// Cascade realisation of a factored transfer function; the gain scales the output.
fn cascade(zeros: &Roots, poles: &Roots, gain: f64) -> StateSpace {
    let mut sections: Vec<Section> =
        poles.pairs.iter().map(|&q| Section { poles: SecPoles::Pair(q), real_zeros: Vec::new(), zero_pair: None }).collect();
    let mut real_poles = poles.real.clone();
    let mut zero_pairs = zeros.pairs.iter();
    // Complex zero pairs go to complex pole pairs first, then to two real poles.
    for sec in sections.iter_mut() {
        match zero_pairs.next() {
            Some(&q) => sec.zero_pair = Some(q),
            None => break,
        }
    }
    for &q in zero_pairs {
        // Properness guarantees two unused real poles remain.
        let (p1, p2) = (real_poles.pop().unwrap_or(0.0), real_poles.pop().unwrap_or(0.0));
        sections.push(Section { poles: SecPoles::TwoReal(p1, p2), real_zeros: Vec::new(), zero_pair: Some(q) });
    }
    sections.extend(real_poles.iter().map(|&p| Section { poles: SecPoles::Real(p), real_zeros: Vec::new(), zero_pair: None }));
    // Real zeros, smallest first, each to the nearest section with a free slot.
    let mut real_zeros = zeros.real.clone();
    real_zeros.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    for z in real_zeros {
        let best = sections.iter_mut().filter(|s| s.free() > 0).min_by(|a, b| a.distance(z).total_cmp(&b.distance(z)));
        if let Some(sec) = best {
            sec.real_zeros.push(z);
        }
    }
    let mut ss = StateSpace::gain(1.0);
    for sec in &sections {
        ss = ss.then(&sec.realise());
    }
    ss.scale_output(gain);
    ss
}
