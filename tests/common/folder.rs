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
