//! The sample-time check of a log's time column against the model.
//!
//! Every step `t[i+1] - t[i]` is compared with the model's `sample_time` `Ts`:
//! * all within [`SILENT`] of `Ts` (rounding of stored time stamps): accepted;
//! * all within [`TOLERANCE`] of `Ts` (a jittered or drifting logger clock of a
//!   few per mille): accepted with one warning;
//! * otherwise (another sample time, a dropped or repeated sample, time in ms
//!   instead of s, time running backwards): one error naming the file, the
//!   measured step and the model's.

/// Relative step deviation accepted without a word.
pub const SILENT: f64 = 1e-4;
/// Relative step deviation accepted with a warning; beyond it is an error.
pub const TOLERANCE: f64 = 1e-2;

/// The outcome of a passing check.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// The steps match the sample time.
    Match,
    /// Within the tolerance, with a warning to print.
    Jitter(String),
}

/// A failed check: the message (without location) and the 0-based index of the worst step.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    /// What is wrong, naming the measured step and the model's.
    pub message: String,
    /// The first sample of the worst step.
    pub at: usize,
    /// True when the mean step itself is off (not a single step).
    pub whole_file: bool,
}

/// Check time stamps `t` (seconds) against the sample time `ts`.
pub fn check(t: &[f64], ts: f64) -> std::result::Result<Verdict, Mismatch> {
    if t.len() < 2 {
        return Ok(Verdict::Match);
    }
    let mean = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
    let (mut worst, mut at) = (0.0f64, 0usize);
    for (i, w) in t.windows(2).enumerate() {
        let dev = ((w[1] - w[0]) / ts - 1.0).abs();
        // `!(dev <= worst)` also takes a NaN step as the worst.
        if !(dev <= worst) {
            worst = dev;
            at = i;
        }
    }
    if worst <= SILENT {
        return Ok(Verdict::Match);
    }
    let tol = format!("tolerance {} %", TOLERANCE * 100.0);
    if worst <= TOLERANCE {
        return Ok(Verdict::Jitter(format!(
            "time steps deviate from the model's sample_time {} s by up to {} % (mean step {} s); accepted ({tol})",
            sig(ts),
            sig(worst * 100.0),
            sig(mean)
        )));
    }
    let mean_off = !(((mean / ts) - 1.0).abs() <= TOLERANCE);
    let message = if mean_off {
        format!(
            "measured time step {} s (mean over the log), but the model's sample_time is {} s ({tol}): resample the log or fix sample_time",
            sig(mean),
            sig(ts)
        )
    } else {
        format!(
            "measured time step {} s from sample {} to {}, but the model's sample_time is {} s (mean step {} s; {tol}): a dropped or repeated sample?",
            sig(t[at + 1] - t[at]),
            at + 1,
            at + 2,
            sig(ts),
            sig(mean)
        )
    };
    Err(Mismatch { message, at, whole_file: mean_off })
}

/// `x` with six significant digits, trailing zeros dropped.
pub fn sig(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let digits = (5 - x.abs().log10().floor() as i32).clamp(0, 20) as usize;
    let s = format!("{x:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_jittered_and_wrong_clocks() {
        let ts = 1e-3;
        let exact: Vec<f64> = (0..1000).map(|i| i as f64 * ts).collect();
        assert_eq!(check(&exact, ts), Ok(Verdict::Match));
        // 3 per mille jitter on alternate steps: a warning.
        let jitter: Vec<f64> = (0..1000).map(|i| i as f64 * ts + if i % 2 == 1 { 3e-3 * ts } else { 0.0 }).collect();
        match check(&jitter, ts) {
            Ok(Verdict::Jitter(w)) => assert!(w.contains("0.3 %") || w.contains("0.6 %"), "{w}"),
            other => panic!("{other:?}"),
        }
        // Half the sample time: the mean is off.
        let fast: Vec<f64> = (0..1000).map(|i| i as f64 * 5e-4).collect();
        let e = check(&fast, ts).unwrap_err();
        assert!(e.whole_file && e.message.contains("0.0005 s") && e.message.contains("0.001 s"), "{}", e.message);
        // One dropped sample (step 2 Ts at sample 500): mean within tolerance, one step not.
        let dropped: Vec<f64> = (0..1000).map(|i| (i + usize::from(i >= 500)) as f64 * ts).collect();
        let e = check(&dropped, ts).unwrap_err();
        assert!(!e.whole_file && e.at == 499 && e.message.contains("0.002 s"), "{e:?}");
        // Backwards time.
        assert!(check(&[0.0, 1e-3, 0.5e-3], ts).is_err());
    }

    #[test]
    fn significant_digits() {
        assert_eq!(sig(0.0005), "0.0005");
        assert_eq!(sig(1.0000002e-3), "0.001");
        assert_eq!(sig(123.456789), "123.457");
        assert_eq!(sig(2.0), "2");
    }
}
