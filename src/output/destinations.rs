//! Where an output set may write: destination checks, and the inputs of this
//! process that no output overwrites.
use super::*;

/// Check that `path` may be replaced by a regular file: absent or a regular file.
pub fn check_file_destination(path: &Path) -> Result<()> {
    let last = path.components().next_back();
    if path.file_name().is_none() || matches!(last, Some(Component::CurDir | Component::ParentDir | Component::RootDir)) {
        return Err(refuse(path, "names a folder, not a file (give a file name for this output)"));
    }
    check_folders_on_the_way(path)?;
    match fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(io_err(path, e)),
        Ok(m) => {
            let t = m.file_type();
            if t.is_file() {
                Ok(())
            } else if t.is_symlink() {
                Err(refuse(path, "is a symbolic link; outputs replace only regular files (remove the link or name another file)"))
            } else if t.is_dir() {
                Err(refuse(path, "is a folder, not a file; outputs replace only regular files (name another file)"))
            } else {
                Err(refuse(
                    path,
                    "is not a regular file (a FIFO, socket or device); outputs replace only regular files (name another file)",
                ))
            }
        }
    }
}

/// Check that every existing ancestor of `path` is a folder (a file on the way is refused).
pub(super) fn check_folders_on_the_way(path: &Path) -> Result<()> {
    let mut cur = path.parent();
    while let Some(dir) = cur.filter(|d| !d.as_os_str().is_empty()) {
        match fs::metadata(dir) {
            Ok(m) if m.is_dir() => return Ok(()),
            Ok(_) => {
                return Err(refuse(dir, format!("is not a folder, so the output {} cannot be written inside it", path.display())));
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => cur = dir.parent(),
            Err(e) => return Err(io_err(dir, e)),
        }
    }
    Ok(())
}

/// Check, before any work, that `dir` can be an output folder: an existing
/// folder, or absent with no file on the way (it is created at commit time).
pub fn check_folder_destination(dir: &Path) -> Result<()> {
    match fs::metadata(dir) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => Err(refuse(dir, "exists and is not a folder; this output is a folder of files (name a new or existing folder)")),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if fs::symlink_metadata(dir).is_ok() {
                return Err(refuse(dir, "is a symbolic link to nothing; name a folder"));
            }
            check_folders_on_the_way(&dir.join("x"))
        }
        Err(e) => Err(io_err(dir, e)),
    }
}

/// Refuse `dest` when it is one of the files this process has read.
pub(super) fn check_not_input(dest: &Path) -> Result<()> {
    if let Some(input) = inputs_read().iter().find(|i| i.is(dest)) {
        return Err(refuse(
            dest,
            format!("is also an input of this command ({}); name another file for the output", input.shown.display()),
        ));
    }
    Ok(())
}

/// A folder made absolute and normalised, symbolic links resolved where it exists
/// (the nearest existing ancestor is resolved, the rest kept as named).
pub(super) fn normal_dir(dir: &Path) -> PathBuf {
    let abs = normal(&dir.join("x"));
    abs.parent().map(Path::to_path_buf).unwrap_or(abs)
}

/// `path` made absolute and lexically normalised (`a/./b/../c` is `a/c`), for comparing names.
pub(super) fn normal(path: &Path) -> PathBuf {
    let abs = if path.is_absolute() { path.to_path_buf() } else { std::env::current_dir().unwrap_or_default().join(path) };
    let mut out = PathBuf::new();
    for c in abs.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    // Resolve the nearest existing ancestor (symbolic links included); the rest is kept as named.
    let mut rest = Vec::new();
    let mut cur = out.parent().map(Path::to_path_buf);
    if let Some(name) = out.file_name() {
        rest.push(name.to_os_string());
    }
    while let Some(dir) = cur {
        if let Ok(c) = fs::canonicalize(&dir) {
            let mut p = c;
            for r in rest.iter().rev() {
                p.push(r);
            }
            return p;
        }
        match dir.file_name() {
            Some(n) => rest.push(n.to_os_string()),
            None => break,
        }
        cur = dir.parent().map(Path::to_path_buf);
    }
    out
}

/// Every file read in this process ([`record_input`], called by `io::read_text`).
static INPUTS: Mutex<Vec<InputFile>> = Mutex::new(Vec::new());

/// Remember `path` as an input of this process (after it was read): no output set overwrites it.
pub fn record_input(path: &Path) {
    INPUTS.lock().unwrap_or_else(|e| e.into_inner()).push(InputFile::new(path));
}

/// The files read so far (an output set refuses to overwrite them).
pub fn inputs_read() -> Vec<InputFile> {
    INPUTS.lock().unwrap_or_else(|e| e.into_inner()).clone()
}

/// A file a command has read, as [`record_input`] records it.
#[derive(Debug, Clone)]
pub struct InputFile {
    /// The name it was read by.
    pub shown: PathBuf,
    canonical: Option<PathBuf>,
    #[cfg(unix)]
    inode: Option<(u64, u64)>,
}

impl InputFile {
    /// Record `path` (called after it was read).
    pub fn new(path: &Path) -> Self {
        #[cfg(unix)]
        let inode = {
            use std::os::unix::fs::MetadataExt;
            fs::metadata(path).ok().map(|m| (m.dev(), m.ino()))
        };
        InputFile {
            shown: path.to_path_buf(),
            canonical: fs::canonicalize(path).ok(),
            #[cfg(unix)]
            inode,
        }
    }

    /// Whether writing `dest` would overwrite this input.
    pub fn is(&self, dest: &Path) -> bool {
        if self.canonical.as_ref().is_some_and(|c| *c == normal(dest) || fs::canonicalize(dest).is_ok_and(|d| d == *c)) {
            return true;
        }
        #[cfg(unix)]
        {
            use std::os::unix::fs::MetadataExt;
            if let (Some(i), Ok(m)) = (self.inode, fs::metadata(dest)) {
                return i == (m.dev(), m.ino());
            }
        }
        false
    }
}
