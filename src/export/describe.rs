//! `--format json` and `--format csv`: the filter described field by field
//! (docs/formats.md, "Export").
use super::filter::{definition, DIFFERENCES, EDGES};
use super::physical::DERIVATIVES;
use super::{Export, Options};
use crate::error::Result;
use crate::text::fmt;
use serde_json::{json, Value};

/// The value of the JSON `format` field.
pub const FORMAT: &str = "kilc-export";
/// The JSON schema version.
pub const VERSION: u32 = 1;

/// The JSON description.
pub fn json(ex: &Export, opts: &Options) -> Result<String> {
    let f = &ex.filter;
    let mut doc = json!({
        "format": FORMAT,
        "version": VERSION,
        "posterior_digest": f.digest,
        "sample_time": f.sample_time,
        "units": {
            "reference": "the model's output unit (the trials' r)",
            "feedforward": "the model's input unit (the trials' f)",
            "taps": "feedforward unit per reference unit",
        },
        "preview": f.preview,
        "history": f.history,
        "fir": {
            "n_ac": f.n_ac,
            "n_c": f.n_c,
            "tau_first": -(f.n_ac as i64),
            "taps": f.taps,
        },
        "nonlinear": f.nonlinear.iter().map(|(nl, g)| json!({"name": nl.name(), "gain": g, "definition": definition(*nl)})).collect::<Vec<_>>(),
        "differences": DIFFERENCES,
        "edges": EDGES,
        "validation": ex.checks,
    });
    if let Some(q) = &ex.fixed {
        doc["fixed"] = json!({"format": q.format.name(), "lsb": q.lsb, "taps": q.taps, "gains": q.gains});
    }
    if let Some((p, on)) = &ex.physical {
        let total = p.total(f);
        let gains: serde_json::Map<String, Value> = DERIVATIVES.iter().zip(total).map(|(d, k)| (d.name().to_string(), json!(k))).collect();
        let fir: serde_json::Map<String, Value> =
            DERIVATIVES.iter().zip(p.fir_gains).map(|(d, k)| (d.name().to_string(), json!(k))).collect();
        let others: Vec<Value> =
            f.nonlinear.iter().filter(|(nl, _)| !DERIVATIVES.contains(nl)).map(|(nl, g)| json!({"name": nl.name(), "gain": g})).collect();
        doc["physical"] = json!({"gains": gains, "fir_gains": fir, "nonlinear": others, "fitted_on": on, "dropped": p.dropped});
    }
    if let Some(l) = opts.limits.f {
        doc["limits"] = json!({"f": l, "df": opts.limits.df});
    }
    crate::io::json_text(&doc, true)
}

/// The CSV table: `kind,name,tau,value,q` with one row per coefficient
/// (`fir`, `nonlinear`, `physical`) and `meta` rows for the scalars.
pub fn csv(ex: &Export) -> String {
    let f = &ex.filter;
    let mut s = String::from("kind,name,tau,value,q\n");
    let meta = [
        ("sample_time", fmt(f.sample_time)),
        ("n_ac", f.n_ac.to_string()),
        ("n_c", f.n_c.to_string()),
        ("preview", f.preview.to_string()),
        ("history", f.history.to_string()),
        ("digest", f.digest.clone()),
    ];
    for (k, v) in meta {
        s.push_str(&format!("meta,{k},,{v},\n"));
    }
    if let Some(q) = &ex.fixed {
        s.push_str(&format!("meta,fixed_format,,{},\nmeta,lsb,,{},\n", q.format.name(), fmt(q.lsb)));
    }
    let q_of = |i: usize, gains: bool| {
        ex.fixed.as_ref().map_or(String::new(), |q| if gains { q.gains[i].to_string() } else { q.taps[i].to_string() })
    };
    for (i, v) in f.taps.iter().enumerate() {
        s.push_str(&format!("fir,{},{},{},{}\n", f.tap_name(i), i as i64 - f.n_ac as i64, fmt(*v), q_of(i, false)));
    }
    for (j, (nl, g)) in f.nonlinear.iter().enumerate() {
        s.push_str(&format!("nonlinear,{},,{},{}\n", nl.name(), fmt(*g), q_of(j, true)));
    }
    if let Some((p, _)) = &ex.physical {
        for (d, k) in DERIVATIVES.iter().zip(p.total(f)) {
            s.push_str(&format!("physical,{},,{},\n", d.name(), fmt(k)));
        }
    }
    s
}
