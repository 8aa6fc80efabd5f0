//! File helpers: reading with path context, and atomic output sets.
//!
//! Every output file is written under a temporary name in its folder and
//! renamed into place only when the whole command has succeeded, so a failed
//! or interrupted run leaves no partial results.
use crate::error::{KilcError, Result};
use std::path::{Path, PathBuf};

/// Read a UTF-8 text file; errors name the path.
pub fn read_text(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|source| KilcError::Io { path: path.display().to_string(), source })?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = 1 + e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count();
        KilcError::input(format!("{}:{line}", path.display()), format!("not UTF-8 text (byte {at})"))
    })
}

/// Files staged under temporary names, renamed into place by [`OutputSet::commit`].
/// Dropping an uncommitted set removes its temporary files.
#[derive(Debug, Default)]
pub struct OutputSet {
    staged: Vec<(PathBuf, PathBuf)>,
    committed: bool,
}

impl OutputSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Check that `dir` exists or can be created and is writable.
    pub fn prepare_dir(dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|source| KilcError::Io { path: dir.display().to_string(), source })?;
        let probe = dir.join(format!(".kilc-write-test-{}", std::process::id()));
        std::fs::write(&probe, b"").map_err(|source| KilcError::Io { path: dir.display().to_string(), source })?;
        let _ = std::fs::remove_file(&probe);
        Ok(())
    }

    /// Stage `contents` for `path` (written now to a temporary sibling).
    pub fn write(&mut self, path: &Path, contents: &[u8]) -> Result<()> {
        let name = path.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_else(|| "out".into());
        let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
        if let Some(parent) = path.parent() {
            if !parent.as_os_str().is_empty() {
                std::fs::create_dir_all(parent).map_err(|source| KilcError::Io { path: parent.display().to_string(), source })?;
            }
        }
        std::fs::write(&tmp, contents).map_err(|source| KilcError::Io { path: path.display().to_string(), source })?;
        self.staged.push((tmp, path.to_path_buf()));
        Ok(())
    }

    /// Rename every staged file into place.
    pub fn commit(mut self) -> Result<()> {
        for (tmp, dest) in &self.staged {
            std::fs::rename(tmp, dest).map_err(|source| KilcError::Io { path: dest.display().to_string(), source })?;
        }
        self.committed = true;
        Ok(())
    }
}

impl Drop for OutputSet {
    fn drop(&mut self) {
        if !self.committed {
            for (tmp, _) in &self.staged {
                let _ = std::fs::remove_file(tmp);
            }
        }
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
        // A quoted string with a newline escape is echoed: keep the message on one line.
        KilcError::input(format!("{origin}:{}:{}", e.line(), e.column()), crate::data::one_line(&clean))
    })
}
