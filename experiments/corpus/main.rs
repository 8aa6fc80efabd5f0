//! The random plant corpus (issue 31): list, write, run and report.
//!
//! ```text
//! cargo run --release --example corpus -- list   --cases 0..40
//! cargo run --release --example corpus -- write  --cases 0..40 --out DIR
//! cargo run --release --example corpus -- run    --cases 0..40 --seeds 0,1,2 [--no-reference] [--runs FILE] [--space FILE]
//! cargo run --release --example corpus -- report --cases 0..40 [--runs FILE] [--out FILE.md]
//! ```
//!
//! `run` tunes each case with each seed (default search space, CPU backend,
//! the entry point of `tests/common/corpus.rs`) and once for the reference
//! ([`runs::reference_run`]), each tune in a child process of this example
//! (`one`), and appends one JSON line per tune to the runs file
//! (`experiments/corpus/runs.jsonl`); runs already there are skipped, so a
//! long run resumes. `--space FILE` tunes in that search space instead of the
//! default (the reference with ten times its `points`), for measuring a
//! candidate default; keep its runs in their own `--runs` file. `report` writes `results.md` and `results_seconds.png` from
//! whatever runs the file holds.
mod args;
#[path = "../../tests/common/corpus.rs"]
mod common_corpus;
mod plot;
mod report;
mod runs;

use std::path::PathBuf;

const DEFAULT_RUNS: &str = "experiments/corpus/runs.jsonl";

fn main() {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    if let Err(e) = dispatch(&argv) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

/// The commands and their options.
const USAGE: &str =
    "usage: corpus list|write|run|report|one [--cases A..B] [--seeds 0,1,2] [--runs FILE] [--out PATH] [--no-reference] [--space FILE]";

fn dispatch(argv: &[String]) -> Result<(), String> {
    // As kilc-tune does: the peak memory recorded is the command line's.
    kilc::limits::return_freed_memory();
    // Help before anything runs (`run --help` once started the whole corpus).
    if argv.iter().any(|a| a == "--help" || a == "-h") || argv.is_empty() {
        println!("{USAGE}");
        return Ok(());
    }
    let cases = args::indices(argv, "--cases", 0..40)?;
    let runs_file = PathBuf::from(args::value(argv, "--runs").unwrap_or(DEFAULT_RUNS));
    match argv.first().map(|s| s.as_str()) {
        Some("list") => {
            for i in cases {
                match kilc::corpus::case(i) {
                    Ok(c) => println!("{} [attempt {}]", c.name, c.attempt),
                    Err(e) => println!("case {i}: error: {e}"),
                }
            }
            Ok(())
        }
        Some("write") => {
            let out = PathBuf::from(args::value(argv, "--out").ok_or("write: --out DIR is required")?);
            for i in cases {
                let c = kilc::corpus::case(i).map_err(|e| e.to_string())?;
                let dir = out.join(format!("case_{i:03}"));
                kilc::corpus::files::write_case(&c, &dir).map_err(|e| e.to_string())?;
                println!("{}: {}", dir.display(), c.name);
            }
            Ok(())
        }
        Some("run") => {
            let seeds = args::indices(argv, "--seeds", 0..3)?;
            let reference = !argv.iter().any(|a| a == "--no-reference");
            runs::run_all(&cases, &seeds, reference, &runs_file, args::value(argv, "--space"))
        }
        Some("one") => {
            let case: u64 = args::value(argv, "--case").ok_or("one: --case I")?.parse().map_err(|_| "one: --case: not a number")?;
            let run = args::value(argv, "--run").ok_or("one: --run seed:S|reference")?;
            runs::one(case, run, args::value(argv, "--space"))
        }
        Some("report") => {
            let out = PathBuf::from(args::value(argv, "--out").unwrap_or("experiments/corpus/results.md"));
            report::write(&cases, &runs_file, &out)
        }
        _ => Err(USAGE.into()),
    }
}
