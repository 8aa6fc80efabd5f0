//! File helpers: reading with path context, and the record of the files read.
//!
//! Outputs go through [`crate::output::OutputSet`] (re-exported here), which
//! refuses to overwrite any file read by [`read_text`].
use crate::error::{KilcError, Result};
pub use crate::output::{inputs_read, OutputSet};
use std::path::Path;

/// Read a UTF-8 text file of at most [`crate::limits::MAX_TEXT_BYTES`]; errors
/// name the path. The file is remembered as an input.
pub fn read_text(path: &Path) -> Result<String> {
    read_text_limited(path, crate::limits::MAX_TEXT_BYTES)
}

/// [`read_text`] with another size limit (trial logs: [`crate::limits::MAX_DATA_BYTES`]).
pub fn read_text_limited(path: &Path, limit: u64) -> Result<String> {
    let bytes = read_bytes_limited(path, limit)?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = 1 + e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count();
        KilcError::input(format!("{}:{line}", path.display()), format!("not UTF-8 text (byte {at})"))
    })
}

/// Read at most `limit` bytes of `path` (a larger file, or an endless one such
/// as `/dev/zero`, is refused naming the file and the limit). The file is
/// remembered as an input, so that no output replaces it.
pub fn read_bytes_limited(path: &Path, limit: u64) -> Result<Vec<u8>> {
    use std::io::Read;
    let io = |source| KilcError::Io { path: path.display().to_string(), source };
    crate::output::settle_before_read(path)?;
    let file = std::fs::File::open(path).map_err(io)?;
    crate::output::record_input(path);
    let mut bytes = Vec::new();
    file.take(limit.saturating_add(1)).read_to_end(&mut bytes).map_err(io)?;
    if bytes.len() as u64 > limit {
        return Err(KilcError::input(
            path.display().to_string(),
            format!("is larger than the limit of {} for this input (reading stopped there)", size_text(limit)),
        ));
    }
    Ok(bytes)
}

/// A byte count as a user reads it (`64 MiB`).
pub fn size_text(bytes: u64) -> String {
    match bytes {
        b if b >= 1 << 30 && b % (1 << 30) == 0 => format!("{} GiB", b >> 30),
        b if b >= 1 << 20 && b % (1 << 20) == 0 => format!("{} MiB", b >> 20),
        b if b >= 1 << 10 && b % (1 << 10) == 0 => format!("{} KiB", b >> 10),
        b => format!("{b} bytes"),
    }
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

/// A JSON value as text (serialising the library's own values cannot fail; if it does, say so).
pub fn json_text(value: &impl serde::Serialize, pretty: bool) -> Result<String> {
    let text = if pretty { serde_json::to_string_pretty(value) } else { serde_json::to_string(value) };
    text.map_err(|e| KilcError::numerical("writing JSON", e.to_string()))
}

/// One of kilc's own JSON files (configuration, posterior, statistics): what
/// [`json_file`] needs beyond parsing.
pub trait JsonFile: serde::de::DeserializeOwned {
    /// Check what the types cannot; errors name the field.
    fn check(&self) -> Result<()>;
    /// The digest the file stores and the digest of its content, where the format has one.
    fn digests(&self) -> Option<(&str, String)> {
        None
    }
}

/// Parse, check and (where the file stores one) verify the digest of JSON text; `origin` names the file in errors.
pub fn json_file<T: JsonFile>(text: &str, origin: &str) -> Result<T> {
    let file: T = parse_json(text, origin)?;
    file.check().map_err(|e| e.at(origin))?;
    if file.digests().is_some_and(|(stored, content)| stored != content) {
        return Err(KilcError::input(
            format!("{origin}: digest"),
            "does not match the file's content (it was edited or damaged after kilc wrote it); write it again with kilc, or delete the digest field to accept the edit",
        ));
    }
    Ok(file)
}

/// Read a file ([`read_text`]) and [`json_file`] it.
pub fn load_json<T: JsonFile>(path: &Path) -> Result<T> {
    json_file(&read_text(path)?, &path.display().to_string())
}
