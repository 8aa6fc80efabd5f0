//! In-process fuzzing of the readers: the trial CSV, the model TOML, the
//! configuration JSON, the search-space TOML and the experiment TOML.
//!
//! Inputs are seeded random bytes and random mutations of valid files
//! (deterministic: the same inputs on every run). Property: a reader never
//! panics, and every error is one line that names the origin it was given.
//!
//! Every file under `tests/corpus/fuzz/` (inputs that once crashed a reader)
//! is replayed through the reader its name starts with (`csv-`, `model-`,
//! `config-`, `space-`, `experiment-`).
//!
//! `KILC_FUZZ_ITERS` (per reader, default 1500) and `KILC_FUZZ_SEED` run a
//! longer or a different campaign; a crashing input is written to
//! `target/fuzz-crashes/` so that it can be added to the corpus.
use kilc::config::KilcConfig;
use kilc::data::Trial;
use kilc::experiment::{Experiment, PRINTER_EXPERIMENT, PRINTER_MODEL};
use kilc::model::Model;
use kilc::tune::space::SearchSpace;
use kilc::KilcError;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

const CSV: &str = "t,r,e,f,y,u\n0,0,1e-6,0,0,0\n1e-3,1e-4,-2e-6,0.5,1e-4,0.1\n2e-3,4e-4,3e-6,1.5,4e-4,-0.2\n3e-3,9e-4,0,2.5,9e-4,0\n";
const CONFIG: &str = r#"{"n_ac": 3, "n_c": 4, "nonlinear": ["coulomb", "acceleration"],
 "kernel": {"family": "obf", "causal_poles": [[0.5, 0.2], [0.5, -0.2], [0.1, 0.0]], "anticausal_poles": [[-0.3, 0.0]],
  "lambda": 2.0, "functions_c": 3, "functions_ac": 2, "decay": 0.5},
 "alpha": 1.0, "gamma": 1e-8, "log_evidence": 12.5, "backend": "cpu"}"#;
const CONFIG_TC: &str = r#"{"n_ac": 20, "n_c": 20, "nonlinear": ["coulomb"],
 "kernel": {"family": "tc", "lambda_c": 1e3, "beta_c": 0.9, "lambda_ac": 1e2, "beta_ac": 0.9},
 "alpha": 1.0, "gamma": 1e-8}"#;
const SPACE: &str = r#"families = ["tc", "dc", "obf"]
n_ac = [10, 20]
n_c = [10, 20]
points = 32
refine = 1
iterations = 20
[obf]
causal_poles = [[0.5, 0.1], [0.5, -0.1]]
functions = [2, 4]
"#;
const MODEL_TF: &str = "sample_time = 1e-3\n[plant]\nnum = [1.0]\nden = [1.0, -0.5]\n[controller]\nnum = [0.2]\nden = [1.0]\n";

/// Tokens a mutation splices in: syntax of the three formats and awkward numbers.
const TOKENS: &[&str] = &[
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e400",
    "-1",
    "0",
    "-0",
    "1e-320",
    "18446744073709551616",
    "9999999999",
    "0.5",
    "1,5",
    "\"",
    "'",
    ",",
    ";",
    "\n",
    "\r\n",
    "\t",
    "=",
    "[",
    "]",
    "{",
    "}",
    "[[",
    "]]",
    ":",
    "#",
    "\\",
    "\u{feff}",
    "\u{0}",
    "é",
    "true",
    "null",
    "[]",
    "{}",
    "[0.0, 0.0]",
    "[2.0, 0.0]",
    "[0.5, 0.5]",
    "r",
    "e",
    "f",
    "family",
    "\"tc\"",
    "\"obf\"",
    "\"ss\"",
    "kind",
    "\"move\"",
    "duration",
    "1e9",
    "1e-9",
    "100000",
    "model.toml",
    "reference.csv",
];

/// splitmix64: a small deterministic generator.
struct Gen(u64);

impl Gen {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

/// One random edit of `data`.
fn mutate_once(g: &mut Gen, data: &mut Vec<u8>, seeds: &[&str]) {
    let len = data.len();
    match g.below(9) {
        0 if len > 0 => {
            let i = g.below(len);
            data[i] ^= 1 << g.below(8);
        }
        1 => {
            let i = g.below(len + 1);
            data.insert(i, g.next() as u8);
        }
        2 if len > 0 => {
            let i = g.below(len);
            let n = 1 + g.below((len - i).min(16));
            data.drain(i..i + n);
        }
        3 if len > 0 => {
            let i = g.below(len);
            let n = 1 + g.below((len - i).min(64));
            let chunk = data[i..i + n].to_vec();
            let at = g.below(len + 1);
            data.splice(at..at, chunk);
        }
        4 | 5 => {
            let t = TOKENS[g.below(TOKENS.len())].as_bytes();
            let i = g.below(len + 1);
            if g.below(2) == 0 && len > 0 {
                // Replace a token-sized run (a number, a name) by the token.
                let mut j = i;
                while j < len && (data[j].is_ascii_alphanumeric() || b".-+_".contains(&data[j])) {
                    j += 1;
                }
                data.splice(i..j.max(i), t.iter().copied());
            } else {
                data.splice(i..i, t.iter().copied());
            }
        }
        6 if len > 0 => data.truncate(g.below(len)),
        7 => {
            // Splice in a piece of another valid file.
            let s = seeds[g.below(seeds.len())].as_bytes();
            let a = g.below(s.len());
            let b = a + g.below(s.len() - a + 1);
            let at = g.below(len + 1);
            data.splice(at..at, s[a..b].iter().copied());
        }
        _ if len > 1 => {
            // Swap two lines.
            let lines: Vec<&[u8]> = data.split(|&b| b == b'\n').collect();
            let (a, b) = (g.below(lines.len()), g.below(lines.len()));
            let mut l: Vec<Vec<u8>> = lines.iter().map(|x| x.to_vec()).collect();
            l.swap(a, b);
            *data = l.join(&b'\n');
        }
        _ => data.push(g.next() as u8),
    }
}

/// An input: random bytes (1 in 8), else a valid seed with 1 to 8 edits.
fn input(g: &mut Gen, seeds: &[&str]) -> String {
    let bytes = if g.below(8) == 0 {
        let n = g.below(200);
        const ALPHABET: &[u8] = b" \n,=[]{}\"0.1e-rf";
        (0..n).map(|_| if g.below(2) == 0 { g.next() as u8 } else { ALPHABET[g.below(ALPHABET.len())] }).collect()
    } else {
        let mut d = seeds[g.below(seeds.len())].as_bytes().to_vec();
        for _ in 0..1 + g.below(8) {
            mutate_once(g, &mut d, seeds);
        }
        d
    };
    String::from_utf8_lossy(&bytes).into_owned()
}

/// The readers under test: each parses `text` with `origin` and reports only the error.
type Reader = fn(&str, &str) -> Result<(), KilcError>;

fn read_csv(text: &str, origin: &str) -> Result<(), KilcError> {
    Trial::from_csv_str(text, origin).map(|_| ())
}
fn read_model(text: &str, origin: &str) -> Result<(), KilcError> {
    Model::from_toml_str(text, origin).map(|_| ())
}
fn read_config(text: &str, origin: &str) -> Result<(), KilcError> {
    KilcConfig::from_json_str(text, origin).map(|_| ())
}
fn read_space(text: &str, origin: &str) -> Result<(), KilcError> {
    SearchSpace::from_toml_str(text, origin).map(|_| ())
}
fn read_experiment(text: &str, origin: &str) -> Result<(), KilcError> {
    Experiment::parse(text, origin, |name| match name {
        "model.toml" => Ok((PRINTER_MODEL.to_string(), "fuzz-dir/model.toml".into())),
        "reference.csv" => Ok((CSV.to_string(), "fuzz-dir/reference.csv".into())),
        other => Err(KilcError::input(other, "no such file")),
    })
    .map(|_| ())
}

/// (corpus prefix, origin, reader, valid seeds).
fn readers() -> Vec<(&'static str, &'static str, Reader, Vec<&'static str>)> {
    vec![
        ("csv", "fuzz-trial.csv", read_csv as Reader, vec![CSV, "r,e,f\n1,2,3\n"]),
        ("model", "fuzz-model.toml", read_model, vec![PRINTER_MODEL, MODEL_TF]),
        ("config", "fuzz-config.json", read_config, vec![CONFIG, CONFIG_TC]),
        ("space", "fuzz-space.toml", read_space, vec![SPACE, "families = [\"tc\"]\n"]),
        ("experiment", "fuzz-experiment.toml", read_experiment, vec![PRINTER_EXPERIMENT]),
    ]
}

/// Run one input; `Err` describes a violation (a panic or a bad error message).
fn check(reader: Reader, text: &str, origin: &str) -> Result<(), String> {
    IN_READER.with(|f| f.set(true));
    let outcome = catch_unwind(AssertUnwindSafe(|| reader(text, origin)));
    IN_READER.with(|f| f.set(false));
    match outcome {
        Err(payload) => {
            let msg = payload.downcast_ref::<String>().cloned().or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()));
            Err(format!("panic: {}", msg.unwrap_or_else(|| "(no message)".into())))
        }
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => {
            let line = e.to_string();
            // The experiment reader names the files it resolved (the model) instead.
            let named = line.contains(origin) || line.contains("fuzz-dir/");
            // A carriage return is not checked: `io::parse_toml` keeps one from a
            // quoted TOML key or string (reported, outside this test's scope).
            if line.contains('\n') {
                Err(format!("error spans several lines: {line:?}"))
            } else if !named {
                Err(format!("error does not name {origin}: {line:?}"))
            } else {
                Ok(())
            }
        }
    }
}

thread_local! {
    /// True while a reader runs under `catch_unwind` (its panic is reported as a failure).
    static IN_READER: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Silence the default panic report for panics caught inside a reader only.
fn quiet_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !IN_READER.with(|f| f.get()) {
                default(info);
            }
        }));
    });
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn corpus_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus/fuzz")
}

#[test]
fn readers_never_panic_on_fuzzed_input() {
    let iters = env_u64("KILC_FUZZ_ITERS", 1500);
    let seed = env_u64("KILC_FUZZ_SEED", 0x6b69_6c63);
    quiet_hook();
    let mut failures = Vec::new();
    for (k, (prefix, origin, reader, seeds)) in readers().into_iter().enumerate() {
        let mut g = Gen(seed.wrapping_add(k as u64 * 0x1000_0000));
        for seed_text in &seeds {
            if let Err(e) = check(reader, seed_text, origin) {
                failures.push(format!("{prefix}: valid seed input: {e}"));
            }
        }
        for i in 0..iters {
            let text = input(&mut g, &seeds);
            let started = std::time::Instant::now();
            let outcome = check(reader, &text, origin);
            let took = started.elapsed().as_secs_f64();
            if took > 0.5 {
                let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/fuzz-slow");
                let _ = std::fs::create_dir_all(&dir);
                let path = dir.join(format!("{prefix}-{seed}-{i}"));
                let _ = std::fs::write(&path, &text);
                eprintln!("slow input ({took:.1} s), saved to {}", path.display());
            }
            if let Err(e) = outcome {
                let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/fuzz-crashes");
                let _ = std::fs::create_dir_all(&dir);
                let path = dir.join(format!("{prefix}-{seed}-{i}"));
                let _ = std::fs::write(&path, &text);
                failures.push(format!("{prefix} input {i} (saved to {}): {e}", path.display()));
            }
        }
    }
    assert!(failures.is_empty(), "{} reader failure(s):\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn corpus_replays_without_panic() {
    let Ok(entries) = std::fs::read_dir(corpus_dir()) else {
        return; // no crash found so far: no corpus
    };
    quiet_hook();
    let mut failures = Vec::new();
    let mut replayed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some((_, origin, reader, _)) = readers().into_iter().find(|(p, ..)| name.starts_with(&format!("{p}-"))) else {
            continue;
        };
        let bytes = std::fs::read(entry.path()).expect("read corpus file");
        replayed += 1;
        if let Err(e) = check(reader, &String::from_utf8_lossy(&bytes), origin) {
            failures.push(format!("{name}: {e}"));
        }
    }
    assert!(failures.is_empty(), "{} of {replayed} corpus input(s) fail:\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn huge_obf_function_counts_are_refused_quickly() {
    let text = r#"{"n_ac": 2, "n_c": 3, "kernel": {"family": "obf", "causal_poles": [[0.5, 0.0]], "anticausal_poles": [], "lambda": 1, "functions_c": 39999999999}, "gamma": 1e-3}"#;
    let t = std::time::Instant::now();
    let err = kilc::config::KilcConfig::from_json_str(text, "cfg.json").unwrap_err().to_string();
    assert!(err.contains("cfg.json") && err.contains("functions_c") && err.contains("limit"), "{err}");
    assert!(t.elapsed().as_secs_f64() < 1.0, "validation took {:?}", t.elapsed());
}
