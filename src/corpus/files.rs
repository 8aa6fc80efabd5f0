//! A corpus case as files for `kilc-tune`: `model.toml` (factored plant and
//! controller), `trial_1.csv` ... (`t, r, e, f`) and `case.md` (the description).
//! Numbers are written with Rust's shortest round-trip formatting, so the
//! files read back to the very bits of the case.
use super::controller::Zpk;
use super::CorpusCase;
use crate::error::Result;
use crate::io::OutputSet;
use faer::c64;
use std::fmt::Write as _;
use std::path::Path;

fn complexes(v: &[c64]) -> String {
    let items: Vec<String> = v.iter().map(|c| format!("[{:?}, {:?}]", c.re, c.im)).collect();
    format!("[{}]", items.join(", "))
}

/// The model TOML of a sampled plant and a controller at `ts`.
pub fn model_toml(plant: &Zpk, controller: &Zpk, ts: f64, index: u64) -> String {
    let mut s = format!("# kilc corpus case {index} (src/corpus): plant and controller in factored form.\nsample_time = {ts:?}\n\n");
    for (name, z) in [("plant", plant), ("controller", controller)] {
        let _ = write!(s, "[{name}]\nzeros = {}\npoles = {}\ngain = {:?}\n\n", complexes(&z.zeros), complexes(&z.poles), z.gain);
    }
    s
}

/// The CSV text of one trial (`t, r, e, f`).
pub fn trial_csv(r: &[f64], e: &[f64], f: &[f64], ts: f64) -> String {
    let mut s = String::from("t,r,e,f\n");
    for k in 0..r.len() {
        let _ = writeln!(s, "{:?},{:?},{:?},{:?}", k as f64 * ts, r[k], e[k], f[k]);
    }
    s
}

/// Write `case` to the folder `dir` (created if needed): `model.toml`,
/// `trial_J.csv` for each trial, `case.md`. All files or none.
pub fn write_case(case: &CorpusCase, dir: &Path) -> Result<()> {
    let mut set = OutputSet::new();
    set.write(&dir.join("model.toml"), case.model_toml.as_bytes())?;
    let mut data = String::new();
    for (j, t) in case.trials.iter().enumerate() {
        let name = format!("trial_{}.csv", j + 1);
        set.write(&dir.join(&name), trial_csv(&t.r, &t.e, &t.f, case.spec.ts).as_bytes())?;
        let _ = write!(data, " --data {name}");
    }
    let md = format!(
        "# kilc corpus case {}\n\n{}\n\nRedrawn attempts: {}\n\nNoise std {:e}, Coulomb {:e}.\n\nTune: `kilc-tune tune --model model.toml{data} --backend cpu`\n",
        case.index,
        case.name,
        if case.rejected.is_empty() { "none".to_string() } else { case.rejected.join("; ") },
        case.settings.noise_std,
        case.settings.coulomb,
    );
    set.write(&dir.join("case.md"), md.as_bytes())?;
    set.commit()
}
