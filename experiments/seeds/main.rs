//! The seed corpus as a table: each data set of tests/common/corpus.rs tuned
//! with the default search space and seeds 0, 1 and 2 (CPU backend).
//!
//! `cargo run --release --example seed_corpus` prints a Markdown table.
#[path = "../../tests/common/corpus.rs"]
mod corpus;

fn main() {
    println!("| data set | seed | answer | structure | log evidence | evaluations | starts reaching it |");
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    for ds in corpus::data_sets() {
        for seed in 0..3 {
            match corpus::tune_default(&ds, seed) {
                Ok(res) => {
                    let (family, s, lp) = corpus::answer(&res);
                    let hits = res.best.diagnostics.as_ref().map_or(0, |d| d.starts_reaching_answer);
                    println!("| {} | {seed} | {family} | {}/{} | {lp:.5} | {} | {hits} |", ds.name, s[0], s[1], res.evaluations);
                }
                Err(e) => println!("| {} | {seed} | error: {e} | | | | |", ds.name),
            }
        }
    }
}
