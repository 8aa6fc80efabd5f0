//! The `KILC_TIMING` profile: where the cost of a tune goes, one line on
//! stderr per phase, line search and batch of refinements. The environment
//! variable is read here only, once per process.
use std::sync::OnceLock;

/// Whether `KILC_TIMING` is set (read once).
pub fn enabled() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| std::env::var_os("KILC_TIMING").is_some())
}

/// Print the profile line `text()` on stderr where the profile is on (`text` is not built otherwise).
pub fn line(text: impl FnOnce() -> String) {
    if enabled() {
        eprintln!("{}", text());
    }
}
