//! File helpers: reading with path context, and the record of the files read.
//!
//! Outputs go through [`crate::output::OutputSet`] (re-exported here), which
//! refuses to overwrite any file read by [`read_text`].
use crate::error::{KilcError, Result};
pub use crate::output::{inputs_read, OutputSet};
use std::path::Path;

/// Read a UTF-8 text file; errors name the path. The file is remembered as an input.
pub fn read_text(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|source| KilcError::Io { path: path.display().to_string(), source })?;
    crate::output::record_input(path);
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = 1 + e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count();
        KilcError::input(format!("{}:{line}", path.display()), format!("not UTF-8 text (byte {at})"))
    })
}

/// Parse TOML into `T`; errors become `FILE:LINE: message` (one line).
pub fn parse_toml<T: serde::de::DeserializeOwned>(text: &str, origin: &str) -> Result<T> {
    toml::from_str(text).map_err(|e| {
        let line = e.span().map_or(1, |s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        let msg = e.message().replace(['\n', '\r'], " ");
        KilcError::input(format!("{origin}:{line}"), msg.trim().to_string())
    })
}

/// Parse JSON into `T`; errors become `FILE:LINE:COLUMN: message` (one line).
pub fn parse_json<T: serde::de::DeserializeOwned>(text: &str, origin: &str) -> Result<T> {
    serde_json::from_str(text).map_err(|e| {
        let msg = e.to_string();
        // serde_json appends " at line L column C"; move it to the front.
        let clean = match msg.rfind(" at line ") {
            Some(i) => msg[..i].to_string(),
            None => msg,
        };
        let clean = if clean.starts_with("expected value") && non_finite_at(text, e.line(), e.column()) {
            "JSON has no NaN or infinity: write a finite number (a value that is not known has no place in this file)".to_string()
        } else {
            clean
        };
        // A quoted string with a newline escape is echoed: keep the message on one line.
        KilcError::input(format!("{origin}:{}:{}", e.line(), e.column()), crate::text::one_line(&clean))
    })
}

/// Whether the text at `line`:`column` (1-based, as serde_json reports them)
/// starts a NaN or infinity spelled as JavaScript or Python would write it.
fn non_finite_at(text: &str, line: usize, column: usize) -> bool {
    let Some(l) = text.lines().nth(line.saturating_sub(1)) else { return false };
    // serde_json's column is the byte after the start of the bad token, or the token's first byte.
    let from = column.saturating_sub(1).min(l.len());
    let starts = |at: usize| {
        let rest = l.get(at..).unwrap_or("").trim_start_matches(['-', '+']).to_ascii_lowercase();
        rest.starts_with("nan") || rest.starts_with("inf")
    };
    starts(from) || (from > 0 && starts(from - 1))
}
