//! A temporary folder of test files.
use std::path::PathBuf;

/// A temporary folder of test files.
pub struct Folder {
    /// The folder (removed when dropped).
    pub dir: tempfile::TempDir,
}

impl Folder {
    /// A new empty temporary folder.
    pub fn new() -> Folder {
        Folder { dir: tempfile::tempdir().expect("tempdir") }
    }
    /// The path of `name` in the folder.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }
    /// Write `contents` to `name` (creating its parent folders) and return its path.
    pub fn file(&self, name: &str, contents: impl AsRef<[u8]>) -> PathBuf {
        let p = self.path(name);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, contents).unwrap();
        p
    }
}

/// Every entry below `dir`: relative path -> contents, `<dir>` for folders,
/// `<link -> target>` for symbolic links (not followed), `<special>` for the
/// others; each file's contents passed through `file` (to blank what differs
/// between two runs of one command).
pub fn snapshot_with(dir: &std::path::Path, file: &dyn Fn(Vec<u8>) -> Vec<u8>) -> std::collections::BTreeMap<PathBuf, Vec<u8>> {
    fn walk(
        base: &std::path::Path,
        dir: &std::path::Path,
        file: &dyn Fn(Vec<u8>) -> Vec<u8>,
        out: &mut std::collections::BTreeMap<PathBuf, Vec<u8>>,
    ) {
        let Ok(rd) = std::fs::read_dir(dir) else { return };
        for e in rd.flatten() {
            let p = e.path();
            let rel = p.strip_prefix(base).unwrap().to_path_buf();
            let t = e.file_type().unwrap();
            if t.is_symlink() {
                out.insert(rel, format!("<link -> {}>", std::fs::read_link(&p).unwrap().display()).into_bytes());
            } else if t.is_dir() {
                out.insert(rel, b"<dir>".to_vec());
                walk(base, &p, file, out);
            } else if t.is_file() {
                // A file renamed away since the listing reads as empty (and then differs).
                out.insert(rel, file(std::fs::read(&p).unwrap_or_default()));
            } else {
                out.insert(rel, b"<special>".to_vec());
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    walk(dir, dir, file, &mut out);
    out
}

/// [`snapshot_with`] with the contents as they are.
#[allow(dead_code)]
pub fn snapshot(dir: &std::path::Path) -> std::collections::BTreeMap<PathBuf, Vec<u8>> {
    snapshot_with(dir, &|b| b)
}

/// The hidden entries below `dir` (temporaries, journals, lists), by relative path.
#[allow(dead_code)]
pub fn hidden(dir: &std::path::Path) -> Vec<PathBuf> {
    snapshot(dir).into_keys().filter(|p| p.file_name().unwrap().to_string_lossy().starts_with('.')).collect()
}
