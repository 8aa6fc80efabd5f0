//! Evidence throughput against batch size, CPU backend and every wgpu adapter
//! with `SHADER_F64`, at the printer size (N = 1200) for n_theta = 202
//! (n_ac = n_c = 100 plus `coulomb`) and n_theta = 402 (n_ac = n_c = 200).
//!
//! For each backend, n_theta and family (`tc`: full rank; `obf` with 4
//! functions per side: low rank) it times `backend.evaluate` on batches of
//! 1, 10, ..., 100,000 candidates of a quasi-random design and reports
//! evaluations per second. A series stops (larger batches marked "not
//! measured: over budget") once one call took longer than `--budget-s` or the
//! next point is projected to take longer than `--max-point-s`. On every
//! measured GPU point the first candidates are compared with the CPU
//! reference (relative tolerance `--tolerance`).
//!
//! Writes `throughput.csv`, `throughput.md` and `throughput.png` into the
//! output folder (default `experiments/gpu/out`).
//!
//! Run with `cargo run --release --example gpu_throughput -- [--out DIR]`, or
//! `experiments/gpu/run.sh`.

use clap::Parser;
use kilc::backend::cpu::{self, CpuBackend};
use kilc::backend::gpu::{list_adapters, AdapterInfo, GpuBackend, GpuOptions};
use kilc::backend::{EvidenceBackend, StatsBank};
use kilc::basis::{Basis, Nonlinear};
use kilc::config::KilcConfig;
use kilc::evidence::{Prepared, Statistics, TrialSignals};
use kilc::experiment::Experiment;
use kilc::kernel::FirLayout;
use kilc::model::simulate_trial;
use kilc::report::{fonts_ready, PALETTE, SANS};
use kilc::rng::Rng;
use kilc::tune::candidate::{Candidate, Stage, Template};
use kilc::tune::design;
use kilc::tune::space::SearchSpace;
use plotters::prelude::*;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Parser, Debug)]
#[command(about = "Evidence evaluations per second against batch size, CPU and GPU backends")]
struct Args {
    /// Output folder for throughput.csv, throughput.md and throughput.png.
    #[arg(long, default_value = "experiments/gpu/out")]
    out: PathBuf,
    /// Stop a series once one call took longer than this (seconds).
    #[arg(long, default_value_t = 5.0)]
    budget_s: f64,
    /// Skip a point whose projected time (from the previous point's rate) exceeds this (seconds).
    #[arg(long, default_value_t = 30.0)]
    max_point_s: f64,
    /// Repeat a call until this much time has accumulated (seconds), for small batches.
    #[arg(long, default_value_t = 0.5)]
    min_time_s: f64,
    /// Batch sizes, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,10,100,1000,10000,100000")]
    batches: Vec<usize>,
    /// n_theta values (202 or 402: n_ac = n_c = (n_theta - 2) / 2), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "202,402")]
    n_theta: Vec<usize>,
    /// Families, comma-separated (`tc`, `obf`).
    #[arg(long, value_delimiter = ',', default_value = "tc,obf")]
    families: Vec<String>,
    /// Only adapters whose name contains this (case-insensitive); default: all with f64.
    #[arg(long)]
    adapter: Option<String>,
    /// Leave out the CPU backend.
    #[arg(long)]
    no_cpu: bool,
    /// Leave out the GPU adapters.
    #[arg(long)]
    no_gpu: bool,
    /// Candidates of each measured GPU batch compared with the CPU.
    #[arg(long, default_value_t = 3)]
    check: usize,
    /// Relative tolerance of the GPU/CPU comparison.
    #[arg(long, default_value_t = 1e-9)]
    tolerance: f64,
    /// OBF functions per side.
    #[arg(long, default_value_t = 8)]
    obf_functions: usize,
    /// Trials of the statistics timing (0: no statistics timing).
    #[arg(long, default_value_t = 10)]
    stats_trials: usize,
    /// Samples per trial of the statistics timing.
    #[arg(long, default_value_t = 100_000)]
    stats_samples: usize,
    /// n_theta of the statistics timing (n_ac = n_c = (n_theta - 2) / 2, plus `coulomb`).
    #[arg(long, default_value_t = 402)]
    stats_n_theta: usize,
    /// Time evaluations with their gradients (what stage 2, pushing, the
    /// order search and the Hessians ask for; on the GPU the device computes
    /// the gradients of TC, DC and identity).
    #[arg(long)]
    gradients: bool,
}

/// One family at one n_theta: statistics, templates and the largest batch.
struct Workload {
    n_theta: usize,
    family: String,
    origin: String,
    bank: StatsBank,
    /// The batch as ratio-form configurations (what a backend scores).
    candidates: Vec<KilcConfig>,
    /// CPU reference of the first candidates: (log evidence, gamma).
    reference: Vec<Option<(f64, f64)>>,
}

/// One measured (or skipped) point.
#[derive(Debug, Clone)]
struct Point {
    backend: String,
    label: String,
    precision: String,
    family: String,
    n_theta: usize,
    batch: usize,
    /// `measured`, `not measured: over budget`, `error: ...`.
    status: String,
    calls: usize,
    seconds_per_call: f64,
    evals_per_s: f64,
    failed: usize,
    /// `reference` (CPU), `ok (max rel 3e-12)`, `MISMATCH (...)`, or empty.
    parity: String,
}

struct Machine {
    cpu: String,
    cores: usize,
    adapters: Vec<AdapterInfo>,
}

fn machine(adapters: &[AdapterInfo]) -> Machine {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split_once(':')).map(|(_, v)| v.trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".to_string());
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    Machine { cpu, cores, adapters: adapters.to_vec() }
}

fn workloads(args: &Args) -> anyhow::Result<Vec<Workload>> {
    let exp = Experiment::printer()?;
    let r = exp.reference.clone();
    let mut rng = Rng::new(exp.seed);
    let sim = simulate_trial(&exp.model, &r, &vec![0.0; r.len()], &exp.settings, &mut rng);
    let cl = exp.model.closed_loop();
    let ts = exp.model.sample_time;
    let zeros = exp.model.plant.zeros();
    let n_max = args.batches.iter().copied().max().unwrap_or(1);
    let mut out = Vec::new();
    for &n_theta in &args.n_theta {
        anyhow::ensure!(n_theta >= 4 && n_theta % 2 == 0, "n_theta {n_theta}: must be even, n_ac = n_c = (n_theta - 2) / 2");
        let side = (n_theta - 2) / 2;
        let basis = Basis { fir: Some(FirLayout { n_ac: side, n_c: side }), nonlinear: vec![Nonlinear::Coulomb] };
        let stats = Statistics::from_trials(&cl, ts, &basis, &[TrialSignals { r: r.clone(), y: sim.e.clone() }])?;
        let bank = StatsBank { by_layout: HashMap::from([((side, side), Prepared::new(&stats))]) };
        for fam in &args.families {
            let text = format!(
                "families = [\"{fam}\"]\nn_ac = [{side}]\nn_c = [{side}]\n[obf]\nrandom_sets = 0\nfunctions = [{}]\n",
                args.obf_functions
            );
            let space = SearchSpace::from_toml_str(&text, "gpu_throughput")?;
            let (templates, fixed): (Vec<Template>, Vec<_>) = kilc::tune::templates(&space, &zeros, 1e-3, 1.0, 0).into_iter().unzip();
            anyhow::ensure!(!templates.is_empty(), "family {fam}: no templates");
            // One template (the first), so every candidate has the same structure.
            let templates = [templates[0].clone()];
            let candidates: Vec<Candidate> = design::points(&templates[0], &fixed[0], n_max, 1)
                .into_iter()
                .map(|x| Candidate { template: 0, x, stage: Stage::Grid })
                .collect();
            let candidates: Vec<KilcConfig> = candidates.iter().map(|c| templates[0].ratio_config(&c.x)).collect();
            let reference = candidates
                .iter()
                .take(args.check)
                .map(|c| cpu::evaluate_one(&bank, c, Default::default()).ok().map(|e| (e.score, e.gamma)))
                .collect();
            let origin = templates[0].origin.clone();
            out.push(Workload { n_theta, family: fam.clone(), origin, bank: bank.clone(), candidates, reference });
        }
    }
    Ok(out)
}

fn rel(a: f64, b: f64) -> f64 {
    if a == b {
        0.0
    } else {
        (a - b).abs() / a.abs().max(b.abs()).max(f64::MIN_POSITIVE)
    }
}

/// Time one backend over the batch sizes of one workload.
fn series(backend: &dyn EvidenceBackend, label: &str, is_cpu: bool, w: &Workload, args: &Args) -> Vec<Point> {
    let mut points = Vec::new();
    let point = |batch: usize, status: String| Point {
        backend: backend.name(),
        label: label.to_string(),
        precision: backend.precision().to_string(),
        family: w.family.clone(),
        n_theta: w.n_theta,
        batch,
        status,
        calls: 0,
        seconds_per_call: f64::NAN,
        evals_per_s: f64::NAN,
        failed: 0,
        parity: String::new(),
    };
    // Warm-up: uploads the statistics to the device (and warms caches on the CPU).
    let _ = backend.evaluate_configs(&w.bank, &w.candidates[..1], request(args));
    let mut stop: Option<String> = None;
    let mut last_rate: Option<f64> = None;
    for &batch in &args.batches {
        if let Some(why) = &stop {
            points.push(point(batch, why.clone()));
            continue;
        }
        if let Some(rate) = last_rate {
            let projected = batch as f64 / rate;
            if projected > args.max_point_s {
                let why = "not measured: over budget".to_string();
                eprintln!("  {label} {} n_theta {} batch {batch}: skipped, projected {projected:.0} s", w.family, w.n_theta);
                points.push(point(batch, why.clone()));
                stop = Some(why);
                continue;
            }
        }
        let cands = &w.candidates[..batch.min(w.candidates.len())];
        let t0 = Instant::now();
        let mut calls = 0;
        let mut results;
        loop {
            results = backend.evaluate_configs(&w.bank, cands, request(args));
            calls += 1;
            let el = t0.elapsed().as_secs_f64();
            if el >= args.min_time_s || el > args.budget_s {
                break;
            }
        }
        let total = t0.elapsed().as_secs_f64();
        let per_call = total / calls as f64;
        let mut p = point(batch, "measured".to_string());
        p.calls = calls;
        p.seconds_per_call = per_call;
        p.evals_per_s = (calls * cands.len()) as f64 / total;
        p.failed = results.iter().filter(|r| r.is_err()).count();
        if p.failed == results.len() {
            let msg = results.iter().find_map(|r| r.as_ref().err().map(|e| e.to_string())).unwrap_or_default();
            p.status = format!("error: {msg}");
            p.evals_per_s = f64::NAN;
        }
        p.parity = if is_cpu {
            "reference".to_string()
        } else {
            let mut worst: f64 = 0.0;
            let mut compared = 0;
            let mut bad = false;
            for (r, reference) in results.iter().zip(&w.reference) {
                match (r, reference) {
                    (Ok(e), Some((le, g))) => {
                        worst = worst.max(rel(e.score, *le)).max(rel(e.gamma, *g));
                        compared += 1;
                    }
                    (Err(_), None) => compared += 1,
                    _ => bad = true,
                }
            }
            if bad || worst > args.tolerance {
                format!("MISMATCH (max rel {worst:.1e} over {compared})")
            } else {
                format!("ok (max rel {worst:.1e} over {compared})")
            }
        };
        eprintln!(
            "  {label} {} n_theta {} batch {batch}: {:.4} s/call x {calls}, {:.1} evals/s, {} failed, parity {}",
            w.family, w.n_theta, per_call, p.evals_per_s, p.failed, p.parity
        );
        if per_call > args.budget_s {
            stop = Some("not measured: over budget".to_string());
        }
        last_rate = p.evals_per_s.is_finite().then_some(p.evals_per_s);
        if !p.status.starts_with("measured") {
            stop = Some("not measured: earlier error".to_string());
        }
        points.push(p);
    }
    points
}

fn fmt_rate(x: f64) -> String {
    if !x.is_finite() {
        return "—".into();
    }
    let digits = if x >= 100.0 {
        0
    } else if x >= 10.0 {
        1
    } else {
        2
    };
    let s = format!("{x:.digits$}");
    match s.split_once('.') {
        Some((int, frac)) => format!("{}.{frac}", grouped(int)),
        None => grouped(&s),
    }
}

/// Thousands separators on a string of digits.
fn grouped(int: &str) -> String {
    let mut out = String::new();
    for (i, ch) in int.chars().enumerate() {
        if i > 0 && (int.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(ch);
    }
    out
}

fn write_csv(path: &Path, points: &[Point]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record([
        "backend",
        "precision",
        "family",
        "n_theta",
        "batch",
        "status",
        "calls",
        "seconds_per_call",
        "evals_per_s",
        "failed",
        "parity",
    ])?;
    for p in points {
        w.write_record([
            p.backend.clone(),
            p.precision.clone(),
            p.family.clone(),
            p.n_theta.to_string(),
            p.batch.to_string(),
            p.status.clone(),
            p.calls.to_string(),
            if p.seconds_per_call.is_finite() { format!("{:.6e}", p.seconds_per_call) } else { String::new() },
            if p.evals_per_s.is_finite() { format!("{:.6e}", p.evals_per_s) } else { String::new() },
            p.failed.to_string(),
            p.parity.clone(),
        ])?;
    }
    w.flush()?;
    Ok(())
}

fn machine_line(m: &Machine) -> String {
    let adapters = if m.adapters.is_empty() {
        "none found".to_string()
    } else {
        m.adapters
            .iter()
            .map(|a| format!("{} ({}, {}, f64 {})", a.name, a.backend, a.device_type, if a.f64 { "yes" } else { "no" }))
            .collect::<Vec<_>>()
            .join("; ")
    };
    format!("{}, {} cores; adapters: {adapters}", m.cpu, m.cores)
}

/// Series in first-appearance order: (label, backend, family, n_theta).
fn series_keys(points: &[Point]) -> Vec<(String, String, String, usize)> {
    let mut keys: Vec<(String, String, String, usize)> = Vec::new();
    for p in points {
        let k = (p.label.clone(), p.backend.clone(), p.family.clone(), p.n_theta);
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    keys
}

fn markdown(m: &Machine, args: &Args, points: &[Point], origins: &[(usize, String, String)]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Evidence throughput against batch size\n");
    let _ = writeln!(s, "Machine: {}.\n", machine_line(m));
    let _ = writeln!(
        s,
        "Printer statistics (N = 1200), one `coulomb` column; evaluations/s of `EvidenceBackend::evaluate` on one batch{} \
         (small batches repeated for at least {} s; GPU after one warm-up call). `—`: not measured (over budget: a call took \
         more than {} s, or the point was projected to take more than {} s).\n",
        if args.gradients { ", each value with its gradient" } else { "" },
        args.min_time_s,
        args.budget_s,
        args.max_point_s
    );
    let _ = writeln!(s, "Templates: {}.\n", origins.iter().map(|(n, f, o)| format!("{f} n_theta {n}: {o}")).collect::<Vec<_>>().join("; "));
    let _ = write!(s, "| backend | precision | family | n_theta |");
    for b in &args.batches {
        let _ = write!(s, " {} |", grouped(&b.to_string()));
    }
    let _ = writeln!(s, " GPU = CPU (first {} of each batch, rel. {:.0e}) |", args.check, args.tolerance);
    let _ = write!(s, "| --- | --- | --- | ---: |");
    for _ in &args.batches {
        let _ = write!(s, " ---: |");
    }
    let _ = writeln!(s, " --- |");
    for (_, backend, family, n_theta) in series_keys(points) {
        let row: Vec<&Point> = points.iter().filter(|p| p.backend == backend && p.family == family && p.n_theta == n_theta).collect();
        let prec = row.first().map(|p| p.precision.clone()).unwrap_or_default();
        let fam = if family == "obf" { format!("obf ({} per side)", args.obf_functions) } else { family.clone() };
        let _ = write!(s, "| {backend} | {prec} | {fam} | {n_theta} |");
        for b in &args.batches {
            let cell = match row.iter().find(|p| p.batch == *b) {
                Some(p) if p.status == "measured" => {
                    let f = if p.failed > 0 { format!(" ({} failed)", p.failed) } else { String::new() };
                    format!("{}{f}", fmt_rate(p.evals_per_s))
                }
                Some(p) if p.status.starts_with("error") => "error".to_string(),
                _ => "—".to_string(),
            };
            let _ = write!(s, " {cell} |");
        }
        let measured: Vec<&&Point> = row.iter().filter(|p| p.status == "measured").collect();
        let parity = if measured.iter().all(|p| p.parity == "reference") {
            "reference".to_string()
        } else {
            let bad = measured.iter().filter(|p| p.parity.starts_with("MISMATCH")).count();
            let worst = measured
                .iter()
                .filter_map(|p| p.parity.split("max rel ").nth(1).and_then(|t| t.split(' ').next()).and_then(|t| t.parse::<f64>().ok()))
                .fold(0.0f64, f64::max);
            if bad == 0 {
                format!("yes, on all {} points (max rel {worst:.0e})", measured.len())
            } else {
                format!("NO on {bad} of {} points (max rel {worst:.0e})", measured.len())
            }
        };
        let _ = writeln!(s, " {parity} |");
    }
    let errors: Vec<&Point> = points.iter().filter(|p| p.status.starts_with("error")).collect();
    if !errors.is_empty() {
        let _ = writeln!(s, "\nErrors:\n");
        for p in errors {
            let _ = writeln!(s, "* {} {} n_theta {} batch {}: {}", p.backend, p.family, p.n_theta, p.batch, p.status);
        }
    }
    s
}

fn plot(path: &Path, m: &Machine, args: &Args, points: &[Point]) -> anyhow::Result<()> {
    if !fonts_ready() {
        anyhow::bail!("embedded DejaVu font rejected");
    }
    let (w, h) = (1400u32, 900u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let measured: Vec<&Point> = points.iter().filter(|p| p.status == "measured" && p.evals_per_s.is_finite()).collect();
    let (lo, hi) = measured.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.evals_per_s), b.max(p.evals_per_s)));
    let (lo, hi) = if lo <= hi { (lo, hi) } else { (1.0, 10.0) };
    let ylo = 10f64.powf(lo.log10().floor());
    let yhi = 10f64.powf(hi.log10().ceil());
    let bmax = args.batches.iter().copied().max().unwrap_or(10) as f64;
    let xhi = 10f64.powf(bmax.log10().ceil()).max(10.0) * 1.5;
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.margin(10, 0, 0, 0);
        let root = root.titled("Evidence evaluations per second against batch size", (SANS, 28).into_font().style(FontStyle::Bold))?;
        let mut sub = machine_line(m);
        if sub.chars().count() > 150 {
            sub = sub.chars().take(147).collect::<String>() + "...";
        }
        root.draw(&Text::new(sub, (20, 0), (SANS, 16).into_font().color(&RGBColor(90, 90, 90))))?;
        let area = root.margin(25, 0, 0, 0);
        let mut c = ChartBuilder::on(&area)
            .margin(20)
            .margin_right(40)
            .x_label_area_size(60)
            .y_label_area_size(100)
            .build_cartesian_2d((0.7f64..xhi).log_scale(), (ylo..yhi).log_scale())?;
        let pow = |v: &f64| {
            let e = v.log10().round();
            if (v.log10() - e).abs() > 1e-6 {
                return String::new();
            }
            match e as i32 {
                0 => "1".into(),
                1 => "10".into(),
                2 => "100".into(),
                e @ 3..=6 => grouped(&10u64.pow(e as u32).to_string()),
                e => format!("1e{e}"),
            }
        };
        c.configure_mesh()
            .x_desc("batch size (candidates per evaluate call)")
            .y_desc("evaluations per second")
            .x_label_formatter(&pow)
            .y_label_formatter(&pow)
            .label_style((SANS, 17))
            .axis_desc_style((SANS, 20))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        let keys = series_keys(points);
        let labels: Vec<String> = keys.iter().map(|k| k.0.clone()).fold(Vec::new(), |mut v, l| {
            if !v.contains(&l) {
                v.push(l);
            }
            v
        });
        for (label, backend, family, n_theta) in &keys {
            let bi = labels.iter().position(|l| l == label).unwrap_or(0);
            let fi = if family == "tc" { 0 } else { 1 };
            let colour = PALETTE[(bi * 2 + fi) % PALETTE.len()];
            let pts: Vec<(f64, f64)> = measured
                .iter()
                .filter(|p| &p.backend == backend && &p.family == family && p.n_theta == *n_theta)
                .map(|p| (p.batch as f64, p.evals_per_s))
                .collect();
            if pts.is_empty() {
                continue;
            }
            let fam = if family == "obf" { format!("obf ({}/side)", args.obf_functions) } else { "tc".to_string() };
            let name = format!("{label} · {fam} · n_θ = {n_theta}");
            let style = colour.stroke_width(3);
            let big = *n_theta > 300;
            if big {
                c.draw_series(DashedLineSeries::new(pts.clone(), 12, 7, style))?;
                c.draw_series(pts.iter().map(|&p| TriangleMarker::new(p, 7, colour.filled())))?.label(name).legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (10, 0)], style)
                        + PathElement::new(vec![(16, 0), (26, 0)], style)
                        + TriangleMarker::new((13, 0), 6, colour.filled())
                });
            } else {
                c.draw_series(LineSeries::new(pts.clone(), style))?;
                c.draw_series(pts.iter().map(|&p| Circle::new(p, 5, colour.filled())))?.label(name).legend(move |(x, y)| {
                    EmptyElement::at((x, y)) + PathElement::new(vec![(0, 0), (26, 0)], style) + Circle::new((13, 0), 5, colour.filled())
                });
            }
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.9))
            .border_style(RGBColor(180, 180, 180))
            .label_font((SANS, 16))
            .margin(10)
            .draw()?;
        root.present()?;
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header()?;
        wr.write_image_data(&buf)?;
        wr.finish()?;
    }
    kilc::report::write_png(path, &bytes)?;
    Ok(())
}

fn short_label(a: &AdapterInfo) -> String {
    // `llvmpipe (LLVM 15.0.6, 256 bits)` -> `llvmpipe`; GPU product names kept whole (shortened).
    let base = a.name.split(" (").next().unwrap_or(&a.name).trim();
    let base: String = base.chars().take(32).collect();
    format!("{base} ({})", a.backend)
}

/// The request of every timed call: values, or values and gradients (`--gradients`).
fn request(args: &Args) -> kilc::backend::Request {
    kilc::backend::Request { gradients: args.gradients, ..Default::default() }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    anyhow::ensure!(!args.batches.is_empty() && !args.batches.contains(&0), "batch sizes must be >= 1");
    std::fs::create_dir_all(&args.out)?;
    let adapters = list_adapters();
    let m = machine(&adapters);
    eprintln!("machine: {}", machine_line(&m));
    eprintln!("building statistics and candidates ...");
    let work = workloads(&args)?;
    let origins: Vec<(usize, String, String)> = work.iter().map(|w| (w.n_theta, w.family.clone(), w.origin.clone())).collect();

    let mut backends: Vec<(Box<dyn EvidenceBackend>, String, bool)> = Vec::new();
    if !args.no_cpu {
        backends.push((Box::new(CpuBackend), format!("cpu ({} threads)", rayon::current_num_threads()), true));
    }
    if !args.no_gpu {
        let mut seen: Vec<String> = Vec::new();
        for a in &adapters {
            if let Some(f) = &args.adapter {
                if !a.name.to_lowercase().contains(&f.to_lowercase()) {
                    continue;
                }
            }
            if !a.f64 {
                eprintln!("adapter {}: no SHADER_F64, not measured", a.name);
                continue;
            }
            if seen.contains(&a.name) {
                continue;
            }
            seen.push(a.name.clone());
            let opts = GpuOptions { adapter: Some(a.name.clone()), ..Default::default() };
            match GpuBackend::with_options(&opts) {
                Ok(b) => {
                    let label = short_label(b.adapter());
                    backends.push((Box::new(b), label, false));
                }
                Err(e) => eprintln!("adapter {}: cannot open: {e}", a.name),
            }
        }
    }
    anyhow::ensure!(!backends.is_empty(), "no backend to measure");

    let mut points = Vec::new();
    for (backend, label, is_cpu) in &backends {
        eprintln!("backend {} ({})", backend.name(), backend.precision());
        for w in &work {
            points.extend(series(backend.as_ref(), label, *is_cpu, w, &args));
        }
    }
    let csv_path = args.out.join("throughput.csv");
    let md_path = args.out.join("throughput.md");
    let png_path = args.out.join("throughput.png");
    write_csv(&csv_path, &points)?;
    let md = markdown(&m, &args, &points, &origins);
    std::fs::write(&md_path, &md)?;
    plot(&png_path, &m, &args, &points)?;
    print!("{md}");
    eprintln!("wrote {}, {}, {}", csv_path.display(), md_path.display(), png_path.display());
    let mismatches = points.iter().filter(|p| p.parity.starts_with("MISMATCH")).count();
    anyhow::ensure!(mismatches == 0, "{mismatches} points where the GPU differs from the CPU");
    if args.stats_trials > 0 {
        let rows = stats_timing(&backends, &args)?;
        let path = args.out.join("statistics.csv");
        let mut csv = String::from("backend,trials,samples_per_trial,n_theta,device,seconds,gram_rel_error_vs_cpu\n");
        let mut md = format!(
            "\n## Statistics of [Phi Y]\n\n{} trials x {} samples, n_theta = {} (`EvidenceBackend::statistics`, one call after a warm-up on a short trial).\n\n| backend | built on | seconds | Gram error vs CPU (relative to column norms) |\n| --- | --- | ---: | ---: |\n",
            args.stats_trials, args.stats_samples, args.stats_n_theta
        );
        for (label, device, secs, err) in &rows {
            let _ = writeln!(
                csv,
                "{label},{},{},{},{},{secs:.4},{}",
                args.stats_trials,
                args.stats_samples,
                args.stats_n_theta,
                device.replace(',', ";"),
                err.map_or("reference".into(), |e| format!("{e:.1e}"))
            );
            let _ = writeln!(md, "| {label} | {device} | {secs:.3} | {} |", err.map_or("reference".into(), |e| format!("{e:.1e}")));
        }
        std::fs::write(&path, csv)?;
        let mut all = std::fs::read_to_string(&md_path)?;
        all.push_str(&md);
        std::fs::write(&md_path, all)?;
        print!("{md}");
        let bad = rows.iter().filter(|r| r.3.is_some_and(|e| e.is_nan() || e > 1e-10)).count();
        anyhow::ensure!(bad == 0, "{bad} backends whose statistics differ from the CPU's");
    }
    Ok(())
}

/// Synthetic trials of the statistics timing: the printer reference tiled to
/// the length, `Y = J r` plus seeded noise.
fn stats_trials(args: &Args) -> anyhow::Result<(kilc::model::ClosedLoop, f64, Basis, Vec<TrialSignals>)> {
    let exp = Experiment::printer()?;
    let cl = exp.model.closed_loop();
    let ts = exp.model.sample_time;
    anyhow::ensure!(args.stats_n_theta >= 4 && args.stats_n_theta.is_multiple_of(2), "--stats-n-theta must be even and >= 4");
    let side = (args.stats_n_theta - 2) / 2;
    let basis = Basis { fir: Some(FirLayout { n_ac: side, n_c: side }), nonlinear: vec![Nonlinear::Coulomb] };
    let mut rng = Rng::new(7);
    let mut trials = Vec::new();
    for k in 0..args.stats_trials {
        let gain = 1.0 - 0.03 * k as f64;
        let r: Vec<f64> = (0..args.stats_samples).map(|t| gain * exp.reference[t % exp.reference.len()]).collect();
        let jr = cl.apply_sp(&r);
        let y: Vec<f64> = jr.iter().map(|v| v + 1e-6 * rng.normal()).collect();
        trials.push(TrialSignals { r, y });
    }
    Ok((cl, ts, basis, trials))
}

/// Largest Gram-entry difference relative to the column norms.
fn gram_error(a: &Statistics, b: &Statistics) -> f64 {
    let (k, p1) = (b.r.nrows().min(a.r.nrows()), b.r.ncols());
    let g = |s: &Statistics, i: usize, j: usize| (0..s.r.nrows()).map(|l| s.r[(l, i)] * s.r[(l, j)]).sum::<f64>();
    let _ = k;
    let mut worst = 0.0f64;
    for i in 0..p1 {
        for j in i..p1 {
            let scale = (g(b, i, i) * g(b, j, j)).sqrt().max(f64::MIN_POSITIVE);
            worst = worst.max((g(a, i, j) - g(b, i, j)).abs() / scale);
        }
    }
    worst
}

/// One statistics timing: backend label, where the statistics were built,
/// seconds, Gram error against the CPU (None for the CPU reference).
type StatsRow = (String, String, f64, Option<f64>);

/// Time `statistics` on every backend (the CPU first, as the reference).
fn stats_timing(backends: &[(Box<dyn EvidenceBackend>, String, bool)], args: &Args) -> anyhow::Result<Vec<StatsRow>> {
    eprintln!("statistics: {} trials x {} samples, n_theta {} ...", args.stats_trials, args.stats_samples, args.stats_n_theta);
    let (cl, ts, basis, trials) = stats_trials(args)?;
    let warm: Vec<TrialSignals> = trials
        .iter()
        .take(1)
        .map(|t| TrialSignals { r: t.r[..basis.n_theta() * 3].to_vec(), y: t.y[..basis.n_theta() * 3].to_vec() })
        .collect();
    let mut reference: Option<Statistics> = None;
    let mut rows = Vec::new();
    let mut order: Vec<usize> = (0..backends.len()).collect();
    order.sort_by_key(|&i| !backends[i].2);
    for i in order {
        let (backend, label, is_cpu) = &backends[i];
        backend.statistics(&cl, ts, &basis, &warm)?;
        let t0 = Instant::now();
        let built = backend.statistics(&cl, ts, &basis, &trials)?;
        let secs = t0.elapsed().as_secs_f64();
        eprintln!("  {label}: {secs:.3} s on {}", built.device);
        let err = if *is_cpu && reference.is_none() {
            None
        } else {
            match &reference {
                Some(r) => Some(gram_error(&built.statistics, r)),
                None => Some(gram_error(&built.statistics, &Statistics::from_trials(&cl, ts, &basis, &trials)?)),
            }
        };
        if *is_cpu && reference.is_none() {
            reference = Some(built.statistics);
        }
        rows.push((label.clone(), built.device, secs, err));
    }
    Ok(rows)
}
