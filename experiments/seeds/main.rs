//! The seed corpus as a table: each data set of tests/common/corpus.rs tuned
//! with the default search space and seeds 0, 1 and 2 (CPU backend).
//!
//! `cargo run --release --example seed_corpus` prints a Markdown table;
//! `-- --sets 0,2 --seeds 0,1,2,3` picks data sets (by index) and seeds.
#[path = "../../tests/common/corpus.rs"]
mod corpus;

/// A comma-separated list of numbers after `flag`, or `default`.
fn list(args: &[String], flag: &str, default: Vec<u64>) -> Vec<u64> {
    match args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)) {
        Some(v) => v.split(',').map(|s| s.trim().parse().unwrap_or_else(|_| panic!("{flag}: not a number: {s}"))).collect(),
        None => default,
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let sets = corpus::data_sets();
    let which = list(&args, "--sets", (0..sets.len() as u64).collect());
    let seeds = list(&args, "--seeds", vec![0, 1, 2]);
    println!("| data set | seed | answer | structure | log evidence | evaluations | starts reaching it | seconds |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    for &i in &which {
        let Some(ds) = sets.get(i as usize) else { panic!("--sets: no data set {i} (there are {})", sets.len()) };
        for &seed in &seeds {
            let start = std::time::Instant::now();
            match corpus::tune_default(ds, seed) {
                Ok(res) => {
                    let (family, s, lp) = corpus::answer(&res);
                    let hits = res.best.diagnostics.as_ref().map_or(0, |d| d.starts_reaching_answer);
                    println!(
                        "| {} | {seed} | {family} | {}/{} | {lp:.5} | {} | {hits} | {:.1} |",
                        ds.name,
                        s[0],
                        s[1],
                        res.evaluations,
                        start.elapsed().as_secs_f64()
                    );
                }
                Err(e) => println!("| {} | {seed} | error: {e} | | | | | |", ds.name),
            }
        }
    }
}
