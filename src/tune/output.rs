//! Tuner outputs: the ranking as a table and as CSV (`candidates.csv`).
use super::TuneResult;
use crate::data::fmt;
use crate::kernel::FAMILIES;

/// Columns before the kernel's.
const LEAD: [&str; 7] = ["rank", "stage", "family", "n_ac", "n_c", "nonlinear", "origin"];
/// Columns after the kernel's.
const TAIL: [&str; 4] = ["alpha", "gamma", "log_evidence", "precision"];

/// The kernel columns of every registered family, merged so that each
/// family's own order is kept (a new column goes right after its predecessor
/// in that family's list).
pub fn kernel_columns() -> Vec<&'static str> {
    let mut out: Vec<&'static str> = Vec::new();
    for f in FAMILIES {
        let mut prev: Option<&str> = None;
        for &c in f.columns() {
            if !out.contains(&c) {
                let at = prev.and_then(|p| out.iter().position(|x| *x == p)).map_or(out.len(), |i| i + 1);
                out.insert(at, c);
            }
            prev = Some(c);
        }
    }
    out
}

/// The ranking as a table: `columns` (the last is `status`) and one row of
/// cells per evaluated candidate, best first, failures last with their
/// reason; an empty cell is a column the candidate has no value for.
#[derive(Debug, Clone, PartialEq)]
pub struct CandidateTable {
    /// The column names.
    pub columns: Vec<String>,
    /// The cells of each candidate, one per column.
    pub rows: Vec<Vec<String>>,
}

impl CandidateTable {
    /// Columns whose cells are text, never numbers (the rest are integers or floats).
    pub const TEXT_COLUMNS: [&'static str; 5] = ["stage", "family", "nonlinear", "origin", "status"];

    /// The table as CSV text (`candidates.csv`: no cell holds a comma).
    pub fn to_csv(&self) -> String {
        let mut out = self.columns.join(",");
        out.push('\n');
        for row in &self.rows {
            out.push_str(&row.join(","));
            out.push('\n');
        }
        out
    }
}

/// The ranking of a search ([`CandidateTable`]).
pub fn candidate_table(res: &TuneResult) -> CandidateTable {
    // The score column is the log evidence unless the search minimised a criterion.
    let score = if res.objective.noise().is_some() { "log_evidence" } else { "score" };
    let columns: Vec<&str> =
        LEAD.iter().copied().chain(kernel_columns()).chain(TAIL.map(|c| if c == "log_evidence" { score } else { c })).collect();
    let mut rows = Vec::with_capacity(res.ranked.len());
    for (i, r) in res.ranked.iter().enumerate() {
        let t = &res.templates[r.candidate.template];
        let cfg = res.config_of(r).unwrap_or_else(|| t.ratio_config(&r.candidate.x));
        let mut cells = vec![String::new(); columns.len()];
        let mut set = |name: &str, v: String| {
            if let Some(j) = columns.iter().position(|c| *c == name) {
                cells[j] = v;
            }
        };
        set("rank", (i + 1).to_string());
        set("stage", r.candidate.stage.to_string());
        set("family", t.family.clone());
        set("n_ac", t.layout.n_ac.to_string());
        set("n_c", t.layout.n_c.to_string());
        set("nonlinear", t.nonlinear.iter().map(|n| n.name()).collect::<Vec<_>>().join(" "));
        set("origin", t.origin.replace(',', ";"));
        for (c, v) in cfg.kernel.family_impl().cells(&cfg.kernel) {
            set(&c, v.replace(',', ";"));
        }
        if !t.nonlinear.is_empty() {
            set("alpha", fmt(cfg.alpha));
        }
        let status = match &r.outcome {
            Ok(e) => {
                set("gamma", fmt(e.gamma));
                set(score, fmt(e.score));
                set("precision", e.precision.to_string());
                "ok".to_string()
            }
            Err(why) => format!("failed: {}", why.replace([',', '\n'], ";")),
        };
        cells.push(status);
        rows.push(cells);
    }
    let columns = columns.into_iter().map(String::from).chain(std::iter::once("status".to_string())).collect();
    CandidateTable { columns, rows }
}

/// `candidates.csv`: [`candidate_table`] as CSV text.
pub fn candidates_csv(res: &TuneResult) -> String {
    candidate_table(res).to_csv()
}
