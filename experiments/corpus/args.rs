//! Command-line helpers of the corpus runner.

/// The value after `flag`.
pub fn value<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).map(|s| s.as_str())
}

/// `a..b` (half-open) or a comma list `1,5,7` after `flag`, or `default`.
pub fn indices(args: &[String], flag: &str, default: std::ops::Range<u64>) -> Result<Vec<u64>, String> {
    let Some(v) = value(args, flag) else { return Ok(default.collect()) };
    if let Some((a, b)) = v.split_once("..") {
        let a: u64 = a.trim().parse().map_err(|_| format!("{flag}: not a number: {a}"))?;
        let b: u64 = b.trim().parse().map_err(|_| format!("{flag}: not a number: {b}"))?;
        return Ok((a..b).collect());
    }
    v.split(',').map(|s| s.trim().parse().map_err(|_| format!("{flag}: not a number: {s}"))).collect()
}
