//! `kilc-tune export`: a learned posterior as a filter for a real-time
//! controller (C header, JSON or CSV), with its validation against `apply`.
use crate::emit;
use anyhow::Result;
use kilc::export::DERIVATIVES;
use kilc::export::{Errors, Export};
use kilc::workflow::export::{export, summary_json, ExportJob, FIGURE};
use std::path::PathBuf;

/// Arguments of `export`.
#[derive(Debug, clap::Args)]
#[command(after_help = "The recorded reference is the one the posterior stores (learn and tune write the last \
trial's); every --reference adds a check. Exit 2, with nothing written, on bad input or an exceeded --limit. \
docs/formats.md describes the three formats field by field.")]
pub struct ExportArgs {
    /// Posterior JSON written by `learn --posterior` or `tune` (DIR/posterior.json).
    #[arg(long)]
    posterior: PathBuf,
    /// Output format: c (a C99 header with a streaming filter), json or csv (the coefficients).
    #[arg(long)]
    format: String,
    /// The exported file.
    #[arg(long)]
    out: PathBuf,
    /// C header with `float` arithmetic and taps instead of `double` (same names).
    #[arg(long)]
    float: bool,
    /// Fixed-point taps, Q15 or Q31, with one power-of-two scale from the largest tap; the
    /// quantisation's error on each reference is reported.
    #[arg(long, value_name = "Q15|Q31")]
    fixed: Option<String>,
    /// Also reduce the FIR part to derivative gains k_v r' + k_a r'' + k_j r''' + k_s r'''' (least
    /// squares on the recorded reference) and report what the reduced filter loses.
    #[arg(long)]
    physical: bool,
    /// Another reference to validate on (CSV with a column `r`, or MAT); repeatable.
    #[arg(long)]
    reference: Vec<PathBuf>,
    /// Map the references' name and units for `r` (and `t`) to kilc's: `r=pos_ref*1e-6`.
    #[arg(long)]
    columns: Option<String>,
    /// Actuator limits: largest |f|, optionally largest |f'| per second (`2.5` or `2.5,400`);
    /// the exported filter's output beyond either on any reference is an error (exit 2).
    #[arg(long, value_name = "F[,DF]")]
    limit: Option<String>,
    /// Folder for the validation figure (export_check.png).
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
    /// Print the validation as JSON.
    #[arg(long)]
    json: bool,
}

fn pair(e: &Option<Errors>) -> String {
    e.map_or("-".into(), |e| format!("{:.3e} / {:.3e}", e.max_abs, e.rms))
}

/// Export and print the validation.
pub fn run(args: ExportArgs) -> Result<()> {
    let job = ExportJob {
        posterior: &args.posterior,
        format: &args.format,
        out: &args.out,
        float: args.float,
        fixed: args.fixed.as_deref(),
        physical: args.physical,
        references: &args.reference,
        columns: args.columns.as_deref(),
        limit: args.limit.as_deref(),
        report: args.report.as_deref(),
    };
    let ex = export(&job)?;
    if args.json {
        return emit(&serde_json::to_string(&summary_json(&ex, &args.out))?);
    }
    emit(&summary(&ex, &args))
}

fn summary(ex: &Export, args: &ExportArgs) -> String {
    let f = &ex.filter;
    let nl: Vec<&str> = f.nonlinear.iter().map(|(n, _)| n.name()).collect();
    let mut s = format!(
        "exported {} ({}, {}): {} FIR taps (n_ac {}, n_c {}), preview {} samples, nonlinear [{}], posterior {}\n",
        args.out.display(),
        args.format,
        if args.float { "float" } else { "double" },
        f.taps.len(),
        f.n_ac,
        f.n_c,
        f.preview,
        nl.join(", "),
        f.digest
    );
    let fixed = ex.fixed.as_ref().map_or("fixed".to_string(), |q| q.format.name().to_string());
    let w = ex.checks.iter().map(|c| c.reference.len()).max().unwrap_or(0).max(9);
    s.push_str(&format!(
        "{:<w$} {:>8} {:>11} {:>11}  {:>23}  {:>23}  {:>23}\n",
        "reference",
        "samples",
        "peak |f|",
        "peak |f'|",
        "full: max / rms",
        format!("{fixed}: max / rms"),
        "physical: max / rms"
    ));
    for c in &ex.checks {
        s.push_str(&format!(
            "{:<w$} {:>8} {:>11.4e} {:>11.4e}  {:>23}  {:>23}  {:>23}\n",
            c.reference,
            c.samples,
            c.peak_f.0,
            c.peak_df.0,
            pair(&Some(c.full)),
            pair(&c.fixed),
            pair(&c.physical)
        ));
        if let Some(e) = c.float {
            s.push_str(&format!("{:<w$} float header against apply: {}\n", "", pair(&Some(e))));
        }
    }
    if let Some((p, on)) = &ex.physical {
        let k = p.total(f);
        let names: Vec<String> = DERIVATIVES.iter().zip(k).map(|(d, v)| format!("{} {v:.6e}", d.name())).collect();
        s.push_str(&format!("physical gains (fitted on {on}): {}", names.join(", ")));
        let others: Vec<String> =
            f.nonlinear.iter().filter(|(n, _)| !DERIVATIVES.contains(n)).map(|(n, g)| format!("{} {g:.6e}", n.name())).collect();
        if !others.is_empty() {
            s.push_str(&format!(", plus {}", others.join(", ")));
        }
        if !p.dropped.is_empty() {
            s.push_str(&format!(" (not separable on that reference, set to 0: {})", p.dropped.join(", ")));
        }
        s.push('\n');
    }
    if let Some(q) = &ex.fixed {
        s.push_str(&format!("fixed point: {} taps, {:e} per step\n", q.format.name(), q.lsb));
    }
    if let Some(dir) = &args.report {
        s.push_str(&format!("figure: {}\n", dir.join(FIGURE).display()));
    }
    s.trim_end().to_string()
}
