//! Tuner outputs: the ranking as CSV (`candidates.csv`).
use super::TuneResult;
use crate::data::fmt;
use crate::kernel::KernelSpec;

const COLUMNS: [&str; 21] = [
    "rank",
    "stage",
    "family",
    "n_ac",
    "n_c",
    "nonlinear",
    "origin",
    "lambda_c",
    "beta_c",
    "rho_c",
    "lambda_ac",
    "beta_ac",
    "rho_ac",
    "lambda",
    "decay",
    "functions",
    "causal_poles",
    "anticausal_poles",
    "alpha",
    "gamma",
    "log_evidence",
];

fn poles(p: &[[f64; 2]]) -> String {
    p.iter().map(|z| if z[1] == 0.0 { fmt(z[0]) } else { format!("{}{:+e}j", fmt(z[0]), z[1]) }).collect::<Vec<_>>().join(" ")
}

/// One row per evaluated candidate, best first, failures last with their reason.
pub fn candidates_csv(res: &TuneResult) -> String {
    let mut out = COLUMNS.join(",");
    out.push_str(",status\n");
    for (i, r) in res.ranked.iter().enumerate() {
        let t = &res.templates[r.candidate.template];
        let cfg = res.config_of(r).unwrap_or_else(|| t.ratio_config(&r.candidate.x));
        let mut cells = vec![String::new(); COLUMNS.len()];
        let mut set = |name: &str, v: String| {
            if let Some(j) = COLUMNS.iter().position(|c| *c == name) {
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
        match &cfg.kernel {
            KernelSpec::Tc { lambda_c, beta_c, lambda_ac, beta_ac } | KernelSpec::Ss { lambda_c, beta_c, lambda_ac, beta_ac } => {
                set("lambda_c", fmt(*lambda_c));
                set("beta_c", fmt(*beta_c));
                set("lambda_ac", fmt(*lambda_ac));
                set("beta_ac", fmt(*beta_ac));
            }
            KernelSpec::Dc { lambda_c, beta_c, rho_c, lambda_ac, beta_ac, rho_ac } => {
                set("lambda_c", fmt(*lambda_c));
                set("beta_c", fmt(*beta_c));
                set("rho_c", fmt(*rho_c));
                set("lambda_ac", fmt(*lambda_ac));
                set("beta_ac", fmt(*beta_ac));
                set("rho_ac", fmt(*rho_ac));
            }
            KernelSpec::Obf { causal_poles, anticausal_poles, lambda, functions_c, decay, .. } => {
                set("lambda", fmt(*lambda));
                set("decay", decay.map(fmt).unwrap_or_default());
                set("functions", functions_c.map(|f| f.to_string()).unwrap_or_default());
                set("causal_poles", poles(causal_poles));
                set("anticausal_poles", poles(anticausal_poles));
            }
            KernelSpec::Identity { lambda } => set("lambda", fmt(*lambda)),
        }
        if !t.nonlinear.is_empty() {
            set("alpha", fmt(cfg.alpha));
        }
        let status = match &r.outcome {
            Ok(e) => {
                set("gamma", fmt(e.gamma));
                set("log_evidence", fmt(e.log_evidence));
                "ok".to_string()
            }
            Err(why) => format!("failed: {}", why.replace([',', '\n'], ";")),
        };
        out.push_str(&cells.join(","));
        out.push(',');
        out.push_str(&status);
        out.push('\n');
    }
    out
}
