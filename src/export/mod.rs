//! `kilc-tune export`: a learned posterior as a filter for a real-time
//! controller, validated against `apply` on the recorded reference and on
//! any other reference given.
//!
//! * `filter`: the filter as `apply` computes it (taps, gains, preview,
//!   edge rule) and a sample-by-sample model of the exported C filter;
//! * `c_header`: the C99 header (`--format c`);
//! * `describe`: the JSON and CSV descriptions (`--format json|csv`);
//! * `fixed`: fixed-point taps (`--fixed Q15|Q31`);
//! * `physical`: the derivative-gain reduction (`--physical`);
//! * `validate`: errors against `apply`, peaks and limits.
internal! { mod c_header; }
internal! { mod describe; }
internal! { mod filter; }
internal! { mod fixed; }
internal! { mod physical; }
internal! { mod validate; }

use crate::error::{KilcError, Result};
use crate::posterior_file::PosteriorFile;
pub use filter::Filter;
pub use fixed::QFormat;
pub use physical::{Physical, DERIVATIVES};
pub use validate::{Check, Errors, Limits};

/// The export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// One C99 header.
    C,
    /// The JSON description.
    Json,
    /// The CSV table of coefficients.
    Csv,
}

impl Format {
    /// Parse `c`, `json` or `csv`; `what` names the option in errors.
    pub fn parse(text: &str, what: &str) -> Result<Self> {
        match text.to_ascii_lowercase().as_str() {
            "c" | "h" => Ok(Format::C),
            "json" => Ok(Format::Json),
            "csv" => Ok(Format::Csv),
            _ => Err(KilcError::input(what, format!("unknown format '{}' (expected one of: c, json, csv)", crate::text::one_line(text)))),
        }
    }
}

/// What to export and how.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// The output format.
    pub format: Format,
    /// `float` arithmetic in the C header (`--float`, C only).
    pub float: bool,
    /// Fixed-point taps (`--fixed`).
    pub fixed: Option<QFormat>,
    /// The derivative-gain reduction (`--physical`).
    pub physical: bool,
    /// Actuator limits (`--limit`).
    pub limits: Limits,
}

/// A reference to validate on, with the name errors and reports use.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedReference {
    /// The file, or `recorded (P.json)`.
    pub name: String,
    /// Its samples.
    pub r: Vec<f64>,
}

/// An export: the file's text and its validation.
#[derive(Debug, Clone)]
pub struct Export {
    /// The filter.
    pub filter: Filter,
    /// The fixed-point taps, for `--fixed`.
    pub fixed: Option<fixed::Quantised>,
    /// The reduction, for `--physical`, and the reference it was fitted on.
    pub physical: Option<(Physical, String)>,
    /// One check per reference: the recorded one first.
    pub checks: Vec<Check>,
    /// The exported file's text.
    pub text: String,
}

/// Export `post` (read from `origin`) on the recorded reference (where the
/// posterior holds one) and the `references` given; the first of them is the
/// one the reduction is fitted on and the fixed-point error reported for.
pub fn export(post: &PosteriorFile, origin: &str, opts: &Options, references: &[NamedReference]) -> Result<Export> {
    if opts.float && opts.format != Format::C {
        return Err(KilcError::input("--float", "applies to --format c only (the JSON and CSV taps are doubles)"));
    }
    let filter = Filter::of_posterior(post, origin)?;
    if opts.float {
        for (i, v) in filter.taps.iter().chain(filter.nonlinear.iter().map(|g| &g.1)).enumerate() {
            if !(*v as f32).is_finite() {
                return Err(KilcError::input(format!("{origin}: theta[{i}]"), format!("{v:e} is not finite as a float (--float)")));
            }
        }
    }
    let mut refs: Vec<NamedReference> = Vec::new();
    if !post.reference.is_empty() {
        refs.push(NamedReference { name: format!("recorded ({origin})"), r: post.reference.clone() });
    }
    refs.extend(references.iter().cloned());
    let Some(first) = refs.first() else {
        return Err(KilcError::input(
            format!("{origin}: reference"),
            "the posterior holds no recorded reference (it was written before kilc stored one); give --reference R.csv to validate on",
        ));
    };
    let fixed = opts.fixed.map(|q| fixed::quantise(&filter, q, origin)).transpose()?;
    let physical = if opts.physical { Some((physical::reduce(&filter, &first.r, &first.name)?, first.name.clone())) } else { None };
    let full = filter::Coefficients { taps: filter.taps.clone(), gains: filter.nonlinear.iter().map(|g| g.1).collect(), scale: None };
    let coef = fixed.as_ref().map_or_else(|| full.clone(), |q| q.coefficients());
    let basis = post.config.basis();
    let mut checks = Vec::new();
    for nr in &refs {
        let r = &nr.r;
        let apply = basis.apply(r, post.sample_time, &post.theta);
        let full_f = filter::stream::<f64>(&filter, &full, r);
        let fixed_f = fixed.as_ref().map(|_| filter::stream::<f64>(&filter, &coef, r));
        let float_f = opts.float.then(|| filter::stream::<f32>(&filter, &coef, r));
        let physical_f = physical.as_ref().map(|(p, _)| p.feedforward(&filter, r));
        let out = float_f.as_deref().or(fixed_f.as_deref()).unwrap_or(&full_f);
        if let Some(t) = apply.iter().chain(out).position(|v| !v.is_finite()) {
            return Err(KilcError::numerical(
                format!("export of {origin} on {}", nr.name),
                format!("f at sample {} is not finite", t % r.len().max(1)),
            ));
        }
        opts.limits.check(out, post.sample_time, &nr.name)?;
        let errs = |x: &Option<Vec<f64>>| x.as_ref().map(|x| Errors::between(x, &apply));
        checks.push(Check {
            reference: nr.name.clone(),
            samples: r.len(),
            peak_f: validate::peak(out),
            peak_df: validate::peak(&validate::rate(out, post.sample_time)),
            exported: (if opts.float {
                "float"
            } else if fixed.is_some() {
                "fixed"
            } else {
                "full"
            })
            .to_string(),
            full: Errors::between(&full_f, &apply),
            float: errs(&float_f),
            fixed: errs(&fixed_f),
            physical: errs(&physical_f),
            signals: validate::Signals { apply, full: full_f, float: float_f, fixed: fixed_f, physical: physical_f },
        });
    }
    let mut ex = Export { filter, fixed, physical, checks, text: String::new() };
    ex.text = match opts.format {
        Format::C => c_header::header(&c_header::Header {
            filter: &ex.filter,
            float: opts.float,
            fixed: ex.fixed.as_ref(),
            physical: ex.physical.as_ref().map(|p| &p.0),
            origin,
        }),
        Format::Json => describe::json(&ex, opts)?,
        Format::Csv => describe::csv(&ex),
    };
    Ok(ex)
}
