//! Exact factor derivatives by forward-mode dual numbers through the recursion.
use super::complex::{Cx, Scalar};
use super::poles::PoleGroup;
use super::recursion::factor_columns;
use super::ObfKernel;
use faer::Mat;
use std::f64::consts::PI;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// A dual number `v + d eps` for forward-mode differentiation.
#[derive(Debug, Clone, Copy)]
struct Dual {
    v: f64,
    d: f64,
}

impl Add for Dual {
    type Output = Dual;
    fn add(self, o: Dual) -> Dual {
        Dual { v: self.v + o.v, d: self.d + o.d }
    }
}
impl Sub for Dual {
    type Output = Dual;
    fn sub(self, o: Dual) -> Dual {
        Dual { v: self.v - o.v, d: self.d - o.d }
    }
}
impl Mul for Dual {
    type Output = Dual;
    fn mul(self, o: Dual) -> Dual {
        Dual { v: self.v * o.v, d: self.d * o.v + self.v * o.d }
    }
}
impl Div for Dual {
    type Output = Dual;
    fn div(self, o: Dual) -> Dual {
        let v = self.v / o.v;
        Dual { v, d: (self.d - v * o.d) / o.v }
    }
}
impl Neg for Dual {
    type Output = Dual;
    fn neg(self) -> Dual {
        Dual { v: -self.v, d: -self.d }
    }
}
impl Scalar for Dual {
    fn cst(x: f64) -> Self {
        Dual { v: x, d: 0.0 }
    }
    fn sqrt(self) -> Self {
        let v = self.v.sqrt();
        Dual { v, d: self.d / (2.0 * v) }
    }
}

/// Which quantity a dual-number pass seeds.
#[derive(Clone, Copy, PartialEq)]
enum Seed {
    Lambda,
    Decay,
    Real { causal: bool, group: usize },
    Modulus { causal: bool, group: usize },
    Angle { causal: bool, group: usize },
}

fn dual_poles(groups: &[PoleGroup], causal: bool, seed: Seed) -> Vec<(Cx<Dual>, bool)> {
    groups
        .iter()
        .enumerate()
        .map(|(j, g)| {
            let [re, im] = g.pole;
            let (mut dre, mut dim) = (0.0, 0.0);
            if seed == (Seed::Real { causal, group: j }) {
                dre = 1.0 - re * re;
            }
            let r = re.hypot(im);
            let angle = im.atan2(re);
            if seed == (Seed::Modulus { causal, group: j }) {
                let dr = r * (1.0 - r);
                dre = dr * angle.cos();
                dim = dr * angle.sin();
            }
            if seed == (Seed::Angle { causal, group: j }) {
                let da = angle * (1.0 - angle / PI);
                dre = -r * angle.sin() * da;
                dim = r * angle.cos() * da;
            }
            (Cx { re: Dual { v: re, d: dre }, im: Dual { v: im, d: dim } }, g.conj_index.is_some())
        })
        .collect()
}

/// `dW` along every coordinate, by one dual-number pass per coordinate.
pub(crate) fn obf_derivatives(k: &ObfKernel, with_decay: bool) -> Vec<Mat<f64>> {
    let mut seeds = vec![Seed::Lambda];
    if with_decay {
        seeds.push(Seed::Decay);
    }
    for (causal, groups) in [(true, &k.groups_c), (false, &k.groups_ac)] {
        for (group, g) in groups.iter().enumerate() {
            if g.conj_index.is_some() {
                seeds.push(Seed::Modulus { causal, group });
                seeds.push(Seed::Angle { causal, group });
            } else {
                seeds.push(Seed::Real { causal, group });
            }
        }
    }
    seeds
        .into_iter()
        .map(|seed| {
            let lambda = Dual { v: k.lambda, d: if seed == Seed::Lambda { k.lambda } else { 0.0 } };
            let dd = if seed == Seed::Decay { k.decay * (1.0 - k.decay) } else { 0.0 };
            let decay = Dual { v: k.decay, d: dd };
            let cols = factor_columns(
                k.layout,
                &dual_poles(&k.groups_c, true, seed),
                k.count_c,
                &dual_poles(&k.groups_ac, false, seed),
                k.count_ac,
                lambda,
                decay,
            );
            Mat::from_fn(k.layout.n_taps(), cols.len(), |r, c| cols[c][r].d)
        })
        .collect()
}
