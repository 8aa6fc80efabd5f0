//! Pole lists: validation, grouping into real poles and conjugate pairs,
//! function counts, and the poles' coordinates.
use super::complex::Cx;
use crate::error::{KilcError, Result};
use crate::kernel::coords::{Hyper, Transform};

/// One real pole or one conjugate pair of a side's pole list.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PoleGroup {
    /// The pole; for a pair the member with positive imaginary part.
    pub pole: [f64; 2],
    /// List index of `pole`.
    pub index: usize,
    /// List index of the conjugate, for a pair.
    pub conj_index: Option<usize>,
}

impl PoleGroup {
    /// Number of functions the group contributes per cycle (1 or 2).
    pub fn size(&self) -> usize {
        if self.conj_index.is_some() {
            2
        } else {
            1
        }
    }
}

/// Validate a side's pole list (field `field`, e.g. `kernel.causal_poles`) and group it.
pub(crate) fn group_poles(field: &str, poles: &[[f64; 2]]) -> Result<Vec<PoleGroup>> {
    for (i, p) in poles.iter().enumerate() {
        let at = format!("{field}[{i}]");
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(KilcError::input(at, format!("pole [{}, {}] is not finite", p[0], p[1])));
        }
        let m2 = p[0] * p[0] + p[1] * p[1];
        if m2 >= 1.0 {
            return Err(KilcError::input(
                at,
                format!("pole [{}, {}] has modulus {} but must lie strictly inside the unit disk", p[0], p[1], m2.sqrt()),
            ));
        }
    }
    let mut used = vec![false; poles.len()];
    let mut groups = Vec::new();
    for i in 0..poles.len() {
        if used[i] {
            continue;
        }
        used[i] = true;
        let p = poles[i];
        if p[1] == 0.0 {
            groups.push(PoleGroup { pole: [p[0], 0.0], index: i, conj_index: None });
            continue;
        }
        let j = (i + 1..poles.len()).find(|&j| !used[j] && poles[j][0] == p[0] && poles[j][1] == -p[1]).ok_or_else(|| {
            KilcError::input(
                format!("{field}[{i}]"),
                format!("complex pole [{}, {}] needs its conjugate [{}, {}] in the list", p[0], p[1], p[0], -p[1]),
            )
        })?;
        used[j] = true;
        let (index, conj_index) = if p[1] > 0.0 { (i, j) } else { (j, i) };
        groups.push(PoleGroup { pole: poles[index], index, conj_index: Some(conj_index) });
    }
    Ok(groups)
}

/// Most functions per side (a factor column each); far beyond any useful FIR length.
pub const MAX_FUNCTIONS: usize = 10_000;

/// Check that `count` functions cycling through `groups` do not split a conjugate pair.
pub(crate) fn check_count(field: &str, groups: &[PoleGroup], count: usize) -> Result<()> {
    if count > MAX_FUNCTIONS {
        return Err(KilcError::input(field, format!("{count} functions exceed the limit of {MAX_FUNCTIONS} per side")));
    }
    if groups.is_empty() {
        return Ok(());
    }
    let mut f = 0;
    let mut g = 0;
    while f < count {
        let grp = &groups[g % groups.len()];
        if f + grp.size() > count {
            return Err(KilcError::input(
                field,
                format!(
                    "{count} functions would end between the two functions of the conjugate pair \
                     [{}, +-{}]; both functions of a pair are needed to keep the kernel real",
                    grp.pole[0], grp.pole[1]
                ),
            ));
        }
        f += grp.size();
        g += 1;
    }
    Ok(())
}

/// Group poles as `(pole, is_pair)` in f64.
pub(crate) fn group_values(groups: &[PoleGroup]) -> Vec<(Cx<f64>, bool)> {
    groups.iter().map(|g| (Cx { re: g.pole[0], im: g.pole[1] }, g.conj_index.is_some())).collect()
}

/// Append the coordinates of a side's pole groups (`side`: `c` or `ac`).
pub(crate) fn pole_hypers(side: &str, groups: &[PoleGroup], out: &mut Vec<Hyper>) {
    for (j, g) in groups.iter().enumerate() {
        let [re, im] = g.pole;
        if g.conj_index.is_some() {
            let h = |what: &str, suffix: &str, t: Transform, v: f64| Hyper {
                name: format!("pole_{side}{j}_{what}"),
                coordinate: format!("obf_{side}{j}_{suffix}"),
                transform: t,
                value: v,
            };
            out.push(h("mod", "logit_mod", Transform::Logit, re.hypot(im)));
            out.push(h("angle", "logit_angle", Transform::LogitAngle, im.atan2(re)));
        } else {
            out.push(Hyper {
                name: format!("pole_{side}{j}"),
                coordinate: format!("obf_{side}{j}_atanh"),
                transform: Transform::Atanh,
                value: re,
            });
        }
    }
}

/// Write a side's poles back from natural values, advancing `values`.
pub(crate) fn poles_from(template: &[[f64; 2]], groups: &[PoleGroup], values: &mut impl Iterator<Item = f64>) -> Vec<[f64; 2]> {
    let mut poles = template.to_vec();
    for g in groups {
        if let Some(ci) = g.conj_index {
            let r = values.next().unwrap_or(f64::NAN);
            let angle = values.next().unwrap_or(f64::NAN);
            let [re0, im0] = g.pole;
            if r == re0.hypot(im0) && angle == im0.atan2(re0) {
                continue; // unchanged: keep the pole's bits (no polar round trip)
            }
            let (re, im) = (r * angle.cos(), r * angle.sin());
            poles[g.index] = [re, im];
            poles[ci] = [re, -im];
        } else {
            poles[g.index] = [values.next().unwrap_or(f64::NAN), 0.0];
        }
    }
    poles
}
