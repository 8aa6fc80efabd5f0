//! Plant families of the corpus: a continuous-time motion system in modal
//! form, sampled exactly with a zero-order hold, with an input delay.
//!
//! Every plant is `P(s) = L(s) (1 - s/z) / M * (R(s) + sum_k sigma_k rho_k / (s^2 + 2 zeta_k w_k s + w_k^2))`
//! with the rigid body `R = 1/s^2` (two integrators) or `1/(s (s + w_v))`
//! (one integrator and viscous damping), flexible modes of residue `sigma rho`
//! relative to the rigid body, an optional amplifier lag `L = w_a/(s + w_a)` and
//! an optional right-half-plane zero `z`. A two-mass system measured at the
//! motor is exactly one mode with `sigma = +1`, `rho = m2/m1`; measured at the
//! load, `sigma = -1`, `rho = 1` (see `experiments/corpus/README.md`).
use super::discrete::{zoh, Continuous};
use super::draw::Draw;
use crate::error::Result;
use crate::model::TransferFunction;
use faer::c64;
use std::f64::consts::PI;

/// The kind of transmission.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A rigid body with 0 to 3 flexible modes.
    Rigid,
    /// Two masses and a spring (one mode), measured at the motor or the load; up to 2 more modes.
    TwoMass,
    /// A belt drive: motor and load coupled by a soft belt (a low mode), measured at the load; up to 2 more modes.
    Belt,
}

impl Kind {
    /// Short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Rigid => "rigid",
            Kind::TwoMass => "two-mass",
            Kind::Belt => "belt",
        }
    }
}

/// One flexible mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mode {
    /// Undamped natural frequency [Hz].
    pub freq_hz: f64,
    /// Damping ratio.
    pub zeta: f64,
    /// Residue sign: +1 collocated-like, -1 non-collocated-like.
    pub sigma: f64,
    /// Residue relative to the rigid body (`rho > 1` with `sigma = -1`: a real right-half-plane zero pair).
    pub rho: f64,
}

/// The drawn physical parameters of a plant.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantSpec {
    /// Transmission kind.
    pub kind: Kind,
    /// Total moving mass [kg] (input gain `1/M`; the belt's input is a motor torque over a pulley radius).
    pub mass: f64,
    /// Input gain factor (the belt's `1/r_pulley`; 1 otherwise).
    pub input_gain: f64,
    /// `None`: two integrators; `Some(f_v)`: one integrator and a viscous pole at `f_v` [Hz].
    pub viscous_hz: Option<f64>,
    /// Flexible modes, lowest first.
    pub modes: Vec<Mode>,
    /// Amplifier lag corner [Hz], if any.
    pub lag_hz: Option<f64>,
    /// Explicit right-half-plane zero [Hz], if any.
    pub rhp_zero_hz: Option<f64>,
    /// Input delay in whole samples.
    pub delay: usize,
}

fn log_uniform(d: &mut Draw, lo: f64, hi: f64) -> f64 {
    d.log_uniform(lo, hi)
}

impl PlantSpec {
    /// Draw a plant for sample time `ts` (the distributions of `experiments/corpus/README.md`).
    pub fn draw(d: &mut Draw, ts: f64) -> PlantSpec {
        let f_nyq = 0.5 / ts;
        let f_max = (0.8 * f_nyq).min(1000.0);
        let kind = match d.index(3) {
            0 => Kind::Rigid,
            1 => Kind::TwoMass,
            _ => Kind::Belt,
        };
        let mass = log_uniform(d, 0.2, 20.0);
        let zeta = |d: &mut Draw| log_uniform(d, 0.005, 0.1);
        let mut modes = Vec::new();
        let extra = match kind {
            Kind::Rigid => d.index(4),
            Kind::TwoMass => {
                let load = d.uniform() < 0.5;
                let (sigma, rho) = if load { (-1.0, 1.0) } else { (1.0, log_uniform(d, 0.2, 5.0)) };
                modes.push(Mode { freq_hz: log_uniform(d, 20.0f64.min(f_max), f_max), zeta: zeta(d), sigma, rho });
                d.index(3)
            }
            Kind::Belt => {
                modes.push(Mode { freq_hz: log_uniform(d, 5.0, 60.0f64.min(f_max)), zeta: zeta(d), sigma: -1.0, rho: 1.0 });
                d.index(3)
            }
        };
        for _ in 0..extra {
            let freq_hz = log_uniform(d, 5.0, f_max);
            let z = zeta(d);
            let u = d.uniform();
            let (sigma, rho) = if u < 0.6 {
                (1.0, log_uniform(d, 0.05, 2.0))
            } else if u < 0.85 {
                (-1.0, log_uniform(d, 0.05, 0.8))
            } else {
                (-1.0, log_uniform(d, 1.2, 3.0))
            };
            modes.push(Mode { freq_hz, zeta: z, sigma, rho });
        }
        modes.sort_by(|a, b| a.freq_hz.total_cmp(&b.freq_hz));
        let input_gain = if kind == Kind::Belt { 1.0 / log_uniform(d, 0.01, 0.05) } else { 1.0 };
        let viscous_hz = if kind == Kind::Rigid && d.uniform() < 0.3 { Some(log_uniform(d, 0.2, 20.0)) } else { None };
        let lag_hz = if d.uniform() < 0.5 { Some(log_uniform(d, 500.0f64.min(0.25 / ts), (5000.0f64).min(0.5 / ts))) } else { None };
        let rhp_zero_hz =
            if d.uniform() < 0.15 { Some(log_uniform(d, 20.0f64.min(0.3 * f_nyq), (300.0f64).min(0.6 * f_nyq))) } else { None };
        let delay = d.index(6);
        PlantSpec { kind, mass, input_gain, viscous_hz, modes, lag_hz, rhp_zero_hz, delay }
    }

    /// Frequencies [Hz] below which the crossover must stay by a factor (lowest mode, RHP zeros).
    pub fn first_resonance_hz(&self) -> Option<f64> {
        self.modes.first().map(|m| m.freq_hz)
    }

    /// Right-half-plane zeros of the continuous plant [Hz]: the explicit one and
    /// those of modes with `sigma = -1`, `rho > 1` (at about `w / sqrt(rho - 1)`).
    pub fn rhp_zeros_hz(&self) -> Vec<f64> {
        let mut z: Vec<f64> = self.rhp_zero_hz.into_iter().collect();
        z.extend(self.modes.iter().filter(|m| m.sigma < 0.0 && m.rho > 1.0).map(|m| m.freq_hz / (m.rho - 1.0).sqrt()));
        z
    }

    /// Whether the continuous plant is non-minimum phase.
    pub fn is_nmp(&self) -> bool {
        !self.rhp_zeros_hz().is_empty()
    }

    /// The continuous plant in modal form (module docs).
    pub fn continuous(&self) -> Continuous {
        let nm = 2 + 2 * self.modes.len();
        let lag = usize::from(self.lag_hz.is_some());
        let n = nm + lag;
        let mut a = vec![0.0; n * n];
        let mut b = vec![0.0; n];
        let mut c = vec![0.0; n];
        let g = self.input_gain / self.mass;
        // The modal blocks take their input from state `n - 1` (the lag) or from u.
        let mut bm = vec![0.0; nm];
        a[1] = 1.0;
        if let Some(fv) = self.viscous_hz {
            a[n + 1] = -2.0 * PI * fv;
        }
        bm[1] = g;
        c[0] = 1.0;
        for (k, m) in self.modes.iter().enumerate() {
            let (i, w) = (2 + 2 * k, 2.0 * PI * m.freq_hz);
            // q' = w v, v' = -w q - 2 zeta w v + sigma rho g / w u: q = sigma rho g / (s^2 + 2 zeta w s + w^2) u.
            a[i * n + i + 1] = w;
            a[(i + 1) * n + i] = -w;
            a[(i + 1) * n + i + 1] = -2.0 * m.zeta * w;
            bm[i + 1] = m.sigma * m.rho * g / w;
            c[i] = 1.0;
        }
        match self.lag_hz {
            Some(fa) => {
                let wa = 2.0 * PI * fa;
                a[(n - 1) * n + n - 1] = -wa;
                b[n - 1] = wa;
                for (i, v) in bm.iter().enumerate() {
                    a[i * n + n - 1] = *v;
                }
            }
            None => b[..nm].copy_from_slice(&bm),
        }
        if let Some(fz) = self.rhp_zero_hz {
            // y = (1 - s/z) q: C <- C - C A / z (C B = 0, so no feedthrough appears).
            let z = 2.0 * PI * fz;
            let ca: Vec<f64> = (0..n).map(|j| (0..n).map(|k| c[k] * a[k * n + j]).sum()).collect();
            c = c.iter().zip(&ca).map(|(ci, cai)| ci - cai / z).collect();
        }
        Continuous { n, a, b, c }
    }

    /// The continuous poles (exact: the modal blocks' eigenvalues).
    pub fn continuous_poles(&self) -> Vec<c64> {
        let mut p = vec![c64::new(0.0, 0.0)];
        p.push(c64::new(self.viscous_hz.map_or(0.0, |f| -2.0 * PI * f), 0.0));
        for m in &self.modes {
            let w = 2.0 * PI * m.freq_hz;
            let wd = w * (1.0 - m.zeta * m.zeta).sqrt();
            p.push(c64::new(-m.zeta * w, wd));
            p.push(c64::new(-m.zeta * w, -wd));
        }
        if let Some(fa) = self.lag_hz {
            p.push(c64::new(-2.0 * PI * fa, 0.0));
        }
        p
    }

    /// The sampled plant with its delay: zeros of the zero-order-hold sample,
    /// poles `e^(s Ts)` of the continuous poles (exact), `delay` poles at 0, gain `C Bd`.
    pub fn sampled(&self, ts: f64) -> Result<(Vec<c64>, Vec<c64>, f64)> {
        let s = zoh(&self.continuous(), ts);
        let zeros = s.zeros()?;
        let mut poles: Vec<c64> = self.continuous_poles().iter().map(|p| (*p * ts).exp()).collect();
        // Exact conjugates (exp of a conjugate is the conjugate, but keep the pairs bit-equal).
        for k in 0..poles.len() {
            if poles[k].im < 0.0 && k > 0 && poles[k - 1].im > 0.0 {
                poles[k] = poles[k - 1].conj();
            }
        }
        poles.extend(std::iter::repeat_n(c64::new(0.0, 0.0), self.delay));
        Ok((zeros, poles, s.gain()))
    }

    /// The sampled plant as a transfer function (see [`PlantSpec::sampled`]).
    pub fn transfer_function(&self, ts: f64) -> Result<TransferFunction> {
        let (z, p, k) = self.sampled(ts)?;
        TransferFunction::from_zpk(z, p, k)
    }

    /// One line: kind, mass, modes, lag, zeros, delay.
    pub fn describe(&self) -> String {
        let mut s = format!("{} M {:.3} kg", self.kind.name(), self.mass);
        match self.viscous_hz {
            Some(f) => s += &format!(", 1 integrator (viscous {f:.2} Hz)"),
            None => s += ", 2 integrators",
        }
        if self.modes.is_empty() {
            s += ", no modes";
        } else {
            let m: Vec<String> = self
                .modes
                .iter()
                .map(|m| format!("{:.1} Hz z{:.3} {}{:.2}", m.freq_hz, m.zeta, if m.sigma > 0.0 { '+' } else { '-' }, m.rho))
                .collect();
            s += &format!(", modes [{}]", m.join("; "));
        }
        if let Some(f) = self.lag_hz {
            s += &format!(", lag {f:.0} Hz");
        }
        let rhp = self.rhp_zeros_hz();
        if !rhp.is_empty() {
            let z: Vec<String> = rhp.iter().map(|f| format!("{f:.1}")).collect();
            s += &format!(", NMP zeros [{}] Hz", z.join(", "));
        }
        s + &format!(", delay {}", self.delay)
    }
}
