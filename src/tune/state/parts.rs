//! Building, reading and changing a [`Search`]: the only ways in, so that its
//! counts (evaluations, the ranking, the templates and their widest boxes) stay
//! consistent.
use super::Search;
use crate::backend::StatsBank;
use crate::evidence::bank::Objective;
use crate::evidence::source::StatisticsSource;
use crate::evidence::Statistics;
use crate::tune::candidate::Template;
use crate::tune::evaluate::Ranked;
use crate::tune::space::SearchSpace;
use std::collections::{BTreeSet, HashMap};

/// What a search starts from (stage 1's result), for [`Search::new`].
pub struct Start<'a> {
    /// The statistics the search was given (its largest structure).
    pub stats: &'a Statistics,
    /// Where larger statistics come from (none: orders only shrink).
    pub source: Option<&'a dyn StatisticsSource>,
    /// The search space.
    pub space: &'a SearchSpace,
    /// What the evaluations score.
    pub objective: Objective,
    /// Prepared statistics per structure.
    pub bank: StatsBank,
    /// The templates of stage 1.
    pub templates: Vec<Template>,
    /// Stage 1's evaluated candidates, ranked.
    pub ranked: Vec<Ranked>,
    /// Stage 1's evaluations.
    pub evaluations: usize,
    /// Largest `n_ac + n_c` allowed.
    pub order_limit: usize,
    /// Stage 1's structures.
    pub structures: BTreeSet<(usize, usize)>,
    /// The evidence backend.
    pub backend: &'a dyn crate::backend::EvidenceBackend,
    /// The run's seed.
    pub seed: u64,
    /// When the search started.
    pub started: std::time::Instant,
    /// Each trial's own statistics where the objective needs folds.
    pub trials: Option<Vec<Statistics>>,
}

/// What a finished search hands to the tune's result ([`Search::finish`]).
pub struct Finished {
    /// Prepared statistics per structure.
    pub bank: StatsBank,
    /// Every template.
    pub templates: Vec<Template>,
    /// Every evaluated candidate.
    pub ranked: Vec<Ranked>,
    /// Evidence evaluations made.
    pub evaluations: usize,
    /// Structures evaluated.
    pub structures: BTreeSet<(usize, usize)>,
    /// Largest `n_ac + n_c` allowed.
    pub order_limit: usize,
    /// When the search started.
    pub started: std::time::Instant,
    /// The structure map of the answer's last structure search.
    pub map: Option<crate::tune::map::StructureMap>,
    /// Most evaluations of the whole search.
    pub budget: usize,
}

impl<'a> Search<'a> {
    /// A search from stage 1's result; the budget is the space's `max_evaluations`.
    pub fn new(start: Start<'a>) -> Self {
        Search {
            stats: start.stats,
            larger: None,
            source: start.source,
            space: start.space,
            objective: start.objective,
            bank: start.bank,
            templates: start.templates,
            ranked: start.ranked,
            evaluations: start.evaluations,
            order_limit: start.order_limit,
            structures: start.structures,
            wide: HashMap::new(),
            backend: start.backend,
            seed: start.seed,
            budget: start.space.max_evaluations,
            started: start.started,
            trials: start.trials,
            map: None,
            bank_use: HashMap::new(),
            bank_clock: 0,
            bank_pins: Default::default(),
            work_by_size: Default::default(),
        }
    }

    /// The end of the search: what the result is made of.
    pub fn finish(self) -> Finished {
        Finished {
            bank: self.bank,
            templates: self.templates,
            ranked: self.ranked,
            evaluations: self.evaluations,
            structures: self.structures,
            order_limit: self.order_limit,
            started: self.started,
            map: self.map,
            budget: self.budget,
        }
    }

    /// The statistics the search was given (its largest structure).
    pub fn stats(&self) -> &'a Statistics {
        self.stats
    }
    /// Statistics rebuilt from the data for a larger maximum structure, if any.
    pub fn larger(&self) -> Option<&Statistics> {
        self.larger.as_ref()
    }
    /// Where larger statistics come from (none: orders only shrink).
    pub fn source(&self) -> Option<&'a dyn StatisticsSource> {
        self.source
    }
    /// The search space.
    pub fn space(&self) -> &'a SearchSpace {
        self.space
    }
    /// What the evaluations score.
    pub fn objective(&self) -> Objective {
        self.objective
    }
    /// Prepared statistics per structure.
    pub fn bank(&self) -> &StatsBank {
        &self.bank
    }
    /// Every template, including widened and moved ones.
    pub fn templates(&self) -> &[Template] {
        &self.templates
    }
    /// Every evaluated candidate.
    pub fn ranked(&self) -> &[Ranked] {
        &self.ranked
    }
    /// Evidence evaluations made.
    pub fn evaluations(&self) -> usize {
        self.evaluations
    }
    /// Largest `n_ac + n_c` allowed.
    pub fn order_limit(&self) -> usize {
        self.order_limit
    }
    /// Structures evaluated.
    pub fn structures(&self) -> &BTreeSet<(usize, usize)> {
        &self.structures
    }
    /// The evidence backend.
    pub fn backend(&self) -> &'a dyn crate::backend::EvidenceBackend {
        self.backend
    }
    /// The run's seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// Evaluations by `n_ac + n_c` in hundreds (the `KILC_TIMING` profile).
    pub fn work_by_size(&self) -> &std::collections::BTreeMap<usize, usize> {
        &self.work_by_size
    }

    /// Count `n` evaluations made outside the search's own batches.
    pub fn count(&mut self, n: usize) {
        self.evaluations += n;
    }
    /// Add an evaluated candidate to the ranking.
    pub fn push_ranked(&mut self, r: Ranked) {
        self.ranked.push(r);
    }
    /// Add a template; its index.
    pub fn push_template(&mut self, t: Template) -> usize {
        self.templates.push(t);
        self.templates.len() - 1
    }
    /// Widen the widest box known for parameter `name` to cover `(lo, hi)`.
    pub fn widen(&mut self, name: &str, lo: f64, hi: f64) {
        let e = self.wide.entry(name.to_string()).or_insert((lo.min(hi), lo.max(hi)));
        *e = (e.0.min(lo.min(hi)), e.1.max(lo.max(hi)));
    }
    /// The structure map of the last structure search, where it applied.
    pub fn map(&self) -> Option<&crate::tune::map::StructureMap> {
        self.map.as_ref()
    }
    /// Sort the ranking, best first.
    pub fn sort_ranked(&mut self) {
        crate::tune::sort_ranked(&mut self.ranked);
    }
    /// Keep the structure map of the last structure search.
    pub fn set_map(&mut self, map: crate::tune::map::StructureMap) {
        self.map = Some(map);
    }
}
