//! The criteria the tuner can search by, each behind one trait ([`Rule`]):
//! what it scores and how, what it needs from the statistics (folds of the
//! trials, a noise variance found first), which keys of a search space it
//! takes, and what it records in the answer. One file per criterion and one
//! line of [`RULES`]; the criterion's name is [`Criterion`] (in
//! [`crate::config`], which stores it). Nothing outside this module matches
//! on the criterion.
//!
//! The values themselves (residual, `tr H`, GCV, SURE, trial CV) are computed
//! in [`super::criteria`] and [`super::trial_cv`]; the evidence in
//! [`super::bank`].
mod evidence;
mod gcv;
mod sure;
mod trial_cv;

use super::bank::{Evaluation, Noise, StatsBank};
use super::Prepared;
pub use crate::config::Criterion;
use crate::config::KilcConfig;
use crate::error::Result;

/// One criterion of the search.
pub trait Rule: Sync {
    /// Its name.
    fn criterion(&self) -> Criterion;

    /// The objective the evaluations score, from the space's noise model and
    /// SURE's noise variance (the space's, or the one found first).
    fn objective(&self, noise: Noise, sigma2: Option<f64>) -> Result<Objective>;

    /// The score of `cfg` (ratio form) on one structure's statistics, with
    /// its gradient where `gradient`.
    fn score_on(&self, prepared: &Prepared, cfg: &KilcConfig, objective: Objective, gradient: bool) -> Result<Evaluation>;

    /// Whether the tuner must first find the evidence optimum, whose `gamma`
    /// this criterion takes as its noise variance (SURE without `noise_variance`).
    fn needs_evidence_first(&self, noise_variance: Option<f64>) -> bool {
        let _ = noise_variance;
        false
    }

    /// Whether it is scored on leave-one-trial-out folds kept beside each
    /// structure's statistics (built from each trial's own statistics).
    fn needs_folds(&self) -> bool {
        false
    }

    /// Whether a search space may set `noise_variance` (SURE's).
    fn takes_noise_variance(&self) -> bool {
        false
    }

    /// Whether a search space may set `gamma` (the evidence's noise model).
    fn takes_gamma(&self) -> bool {
        false
    }

    /// Whether the score is the log evidence (the answer then has a Laplace
    /// region and a landscape, and the summary names no other value).
    fn is_evidence(&self) -> bool {
        false
    }

    /// The answer's `gamma` from the one its evaluation carried (default: that one).
    fn answer_gamma(&self, bank: &StatsBank, ratio: &KilcConfig, gamma: f64) -> Result<f64> {
        let _ = (bank, ratio);
        Ok(gamma)
    }

    /// Record in `best` (user units) the criterion's value in its own units
    /// and the log evidence beside it; `score` is the answer's score, `ratio`
    /// its ratio form, `bank` the statistics of its structure.
    fn record(&self, best: &mut KilcConfig, bank: &StatsBank, ratio: &KilcConfig, objective: Objective, score: f64) -> Result<()>;

    /// The warning where the Hessian of the score at the optimum is not negative definite.
    fn hessian_warning(&self) -> String {
        format!(
            "the Hessian of the {} score at the optimum is not negative definite: the optimum is a ridge or a saddle",
            self.criterion().name()
        )
    }
}

/// Every criterion's rule, in the order of [`Criterion::ALL`].
pub static RULES: [&dyn Rule; 4] = [&evidence::EvidenceRule, &gcv::GcvRule, &sure::SureRule, &trial_cv::TrialCvRule];

/// The rule of a criterion.
pub fn rule(criterion: Criterion) -> &'static dyn Rule {
    RULES.iter().copied().find(|r| r.criterion() == criterion).unwrap_or(RULES[0])
}

/// What an evaluation scores: the value the tuner maximises,
/// [`super::Evaluation::score`]. Every score is on a log-likelihood scale (nats),
/// so that the search's tolerances (0.01 nats between basins, 0.05 nats for
/// one basin) mean the same for each.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Objective {
    /// The log evidence `log p(Y)` with `gamma` entering as the noise model says.
    Evidence(Noise),
    /// `-N/2 ln GCV` (the profiled Gaussian log likelihood of a residual
    /// variance of GCV): maximising it minimises GCV.
    Gcv,
    /// `-SURE / (2 sigma2)` with `sigma2` the fixed noise variance (user
    /// units): maximising it minimises SURE.
    Sure {
        /// The noise variance SURE weighs `tr H` with, units of `gamma`.
        sigma2: f64,
    },
    /// `-(N/2) ln(CV / N)` with `CV = sum_j ||Y_j - Phi_j theta*_{-j}||^2`
    /// the leave-one-trial-out prediction error (user units, `N` the samples
    /// of all trials): maximising it minimises CV. Scored on the folds kept
    /// beside a structure's statistics ([`super::Prepared::folds`],
    /// [`super::trial_cv`]): one factorisation per trial.
    TrialCv,
}

impl Default for Objective {
    fn default() -> Self {
        Objective::Evidence(Noise::Profiled)
    }
}

impl Objective {
    /// The log evidence with profiled noise (the default objective).
    pub const EVIDENCE: Objective = Objective::Evidence(Noise::Profiled);

    /// The noise model where the objective is the evidence.
    pub fn noise(&self) -> Option<Noise> {
        match *self {
            Objective::Evidence(n) => Some(n),
            _ => None,
        }
    }

    /// The criterion this objective scores.
    pub fn criterion(&self) -> Criterion {
        match self {
            Objective::Evidence(_) => Criterion::Evidence,
            Objective::Gcv => Criterion::Gcv,
            Objective::Sure { .. } => Criterion::Sure,
            Objective::TrialCv => Criterion::TrialCv,
        }
    }

    /// SURE's noise variance (`None` for every other objective).
    pub fn sure_sigma2(&self) -> Option<f64> {
        match *self {
            Objective::Sure { sigma2 } => Some(sigma2),
            _ => None,
        }
    }

    /// The rule that scores it.
    pub fn rule(&self) -> &'static dyn Rule {
        rule(self.criterion())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_criterion_has_one_rule_whose_objective_is_its_own() {
        for c in Criterion::ALL {
            let found: Vec<_> = RULES.iter().filter(|r| r.criterion() == c).collect();
            assert_eq!(found.len(), 1, "{} has {} rules", c.name(), found.len());
            let o = rule(c).objective(Noise::Profiled, Some(2.0)).unwrap();
            assert_eq!(o.criterion(), c);
            assert_eq!(o.rule().criterion(), c);
        }
        assert_eq!(RULES.len(), Criterion::ALL.len());
    }

    #[test]
    fn only_sure_takes_and_needs_a_noise_variance_and_only_the_evidence_gamma() {
        for r in RULES {
            let c = r.criterion();
            assert_eq!(r.takes_noise_variance(), c == Criterion::Sure, "{}", c.name());
            assert_eq!(r.needs_evidence_first(None), c == Criterion::Sure, "{}", c.name());
            assert!(!r.needs_evidence_first(Some(1.0)), "{}", c.name());
            assert_eq!(r.takes_gamma(), c == Criterion::Evidence, "{}", c.name());
            assert_eq!(r.is_evidence(), c == Criterion::Evidence, "{}", c.name());
            assert_eq!(r.needs_folds(), c == Criterion::TrialCv, "{}", c.name());
        }
        assert!(rule(Criterion::Sure).objective(Noise::Profiled, None).is_err());
    }
}
