//! Staged, all-or-nothing output sets: what every command writes goes through
//! an [`OutputSet`].
//!
//! A command stages its files in memory ([`OutputSet::write`]) and commits
//! them together at the end ([`OutputSet::commit`]):
//!
//! 1. every destination is checked before anything is written: it must be a
//!    regular file or absent (a symbolic link, FIFO, socket, device or folder is
//!    refused), named once, not the same file as one of the command's inputs
//!    (canonical path or same inode), and every existing folder on its way must
//!    be a folder;
//! 2. stale temporaries `.NAME.PID.tmp` / `.NAME.PID.old` of these outputs
//!    left by a process that no longer runs (a `kill -9`) are removed;
//! 3. missing folders are created (the one rule for every command: missing
//!    parent folders of an output are created, like `mkdir -p`, at commit
//!    time and removed again if the commit fails);
//! 4. every file is written to a temporary `.NAME.PID.tmp` in its destination's
//!    folder, existing destinations are hard-linked to `.NAME.PID.old`, and all
//!    temporaries are renamed into place in one pass;
//! 5. a failure at any step undoes the earlier ones: the previous files come
//!    back from their `.old` links, new files and created folders are removed,
//!    so the destinations hold either the complete old set or the complete new
//!    set.
//!
//! SIGINT, SIGTERM and SIGHUP wait for a commit in progress to finish (or to
//! roll back) and then end the process ([`install_signal_handling`]); outside
//! a commit no temporary file exists, so nothing is left behind.
use crate::error::{KilcError, Result};
use std::fs;
use std::path::{Component, Path, PathBuf};
use std::sync::Mutex;

/// Held for the whole of a commit; the signal thread takes it before exiting,
/// so an interrupt never lands between the first and the last rename.
static COMMIT: Mutex<()> = Mutex::new(());

/// Files staged in memory, committed together by [`OutputSet::commit`].
/// Dropping an uncommitted set writes nothing.
#[derive(Debug, Default)]
pub struct OutputSet {
    staged: Vec<(PathBuf, Vec<u8>)>,
    fail_rename_at: Option<usize>,
}

/// A file of a commit in progress.
struct Entry<'a> {
    dest: &'a Path,
    tmp: PathBuf,
    old: PathBuf,
    had_old: bool,
    installed: bool,
}

fn io_err(path: &Path, source: std::io::Error) -> KilcError {
    KilcError::Io { path: path.display().to_string(), source }
}

fn refuse(path: &Path, message: impl Into<String>) -> KilcError {
    KilcError::input(path.display().to_string(), message)
}

/// The folder a path lives in (`.` for a bare name).
fn folder_of(path: &Path) -> &Path {
    path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// The hidden sibling `.NAME.PID.EXT` of `dest`.
fn sibling(dest: &Path, pid: u32, ext: &str) -> PathBuf {
    let name = dest.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_else(|| "out".into());
    dest.with_file_name(format!(".{name}.{pid}.{ext}"))
}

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
fn check_folders_on_the_way(path: &Path) -> Result<()> {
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

/// Whether the process `pid` is running (unknown counts as running).
fn alive(pid: u32) -> bool {
    #[cfg(unix)]
    {
        let Ok(p) = libc::pid_t::try_from(pid) else { return true };
        // SAFETY: kill with signal 0 sends nothing; it only checks the process exists.
        let r = unsafe { libc::kill(p, 0) };
        r == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
    }
    #[cfg(not(unix))]
    {
        let _ = pid;
        true
    }
}

/// Remove the temporaries `.NAME.PID.tmp` / `.NAME.PID.old` of `dest` whose process is gone.
/// Returns the paths removed.
pub fn sweep_stale(dest: &Path) -> Vec<PathBuf> {
    let Some(name) = dest.file_name().map(|n| n.to_string_lossy().to_string()) else { return vec![] };
    let Ok(rd) = fs::read_dir(folder_of(dest)) else { return vec![] };
    let prefix = format!(".{name}.");
    let mut removed = Vec::new();
    for e in rd.flatten() {
        let file = e.file_name().to_string_lossy().to_string();
        let Some(rest) = file.strip_prefix(&prefix) else { continue };
        let Some((pid, ext)) = rest.split_once('.') else { continue };
        let Ok(pid) = pid.parse::<u32>() else { continue };
        if (ext == "tmp" || ext == "old") && pid != std::process::id() && !alive(pid) {
            let p = e.path();
            if e.file_type().is_ok_and(|t| t.is_file()) && fs::remove_file(&p).is_ok() {
                removed.push(p);
            }
        }
    }
    removed
}

impl OutputSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Stage `contents` for `path`; nothing is written before [`OutputSet::commit`].
    /// The same file staged again with the same contents (`demo --results OUT/results.md`)
    /// is written once; with other contents the commit refuses it.
    pub fn write(&mut self, path: &Path, contents: &[u8]) -> Result<()> {
        check_file_destination(path)?;
        let key = normal(path);
        if self.staged.iter().any(|(p, c)| c == contents && normal(p) == key) {
            return Ok(());
        }
        self.staged.push((path.to_path_buf(), contents.to_vec()));
        Ok(())
    }

    /// The staged destinations, in order.
    pub fn destinations(&self) -> Vec<&Path> {
        self.staged.iter().map(|(p, _)| p.as_path()).collect()
    }

    /// Make the rename of the `k`-th file fail (tests of the roll-back only).
    #[doc(hidden)]
    pub fn fail_rename_at(&mut self, k: usize) {
        self.fail_rename_at = Some(k);
    }

    /// Check every destination (see the module documentation).
    fn check(&self) -> Result<()> {
        let inputs = inputs_read();
        let mut seen: Vec<PathBuf> = Vec::new();
        for (dest, _) in &self.staged {
            check_file_destination(dest)?;
            let key = normal(dest);
            if seen.contains(&key) {
                return Err(refuse(dest, "is named for two outputs of this command (give each output its own file)"));
            }
            if let Some(input) = inputs.iter().find(|i| i.is(dest)) {
                return Err(refuse(
                    dest,
                    format!("is also an input of this command ({}); name another file for the output", input.shown.display()),
                ));
            }
            seen.push(key);
        }
        Ok(())
    }

    /// Write every staged file, all or nothing (see the module documentation).
    pub fn commit(self) -> Result<()> {
        self.check()?;
        for (dest, _) in &self.staged {
            sweep_stale(dest);
        }
        let _guard = COMMIT.lock().unwrap_or_else(|e| e.into_inner());
        let mut created: Vec<PathBuf> = Vec::new();
        let pid = std::process::id();
        let mut entries: Vec<Entry> = self
            .staged
            .iter()
            .map(|(dest, _)| Entry {
                dest,
                tmp: sibling(dest, pid, "tmp"),
                old: sibling(dest, pid, "old"),
                had_old: false,
                installed: false,
            })
            .collect();
        let result = self.stage_all(&mut entries, &mut created);
        let result = result.and_then(|()| self.rename_all(&mut entries));
        if result.is_err() {
            roll_back(&mut entries, &created);
        } else {
            for e in &entries {
                let _ = fs::remove_file(&e.old);
            }
        }
        result
    }

    /// Create missing folders, write the temporaries and link the old files.
    fn stage_all(&self, entries: &mut [Entry], created: &mut Vec<PathBuf>) -> Result<()> {
        for ((_, contents), e) in self.staged.iter().zip(entries.iter_mut()) {
            create_folders(folder_of(e.dest), created)?;
            write_new(&e.tmp, contents).map_err(|err| io_err(e.dest, err))?;
            if fs::symlink_metadata(e.dest).is_ok_and(|m| m.is_file()) {
                let _ = fs::remove_file(&e.old);
                if fs::hard_link(e.dest, &e.old).is_err() {
                    fs::copy(e.dest, &e.old).map_err(|err| io_err(e.dest, err))?;
                }
                e.had_old = true;
            }
        }
        Ok(())
    }

    /// Rename every temporary into place, in one pass.
    fn rename_all(&self, entries: &mut [Entry]) -> Result<()> {
        for (k, e) in entries.iter_mut().enumerate() {
            // A destination replaced meanwhile by something that is not a file is not overwritten.
            check_file_destination(e.dest)?;
            if self.fail_rename_at == Some(k) {
                return Err(io_err(e.dest, std::io::Error::other("injected rename failure")));
            }
            fs::rename(&e.tmp, e.dest).map_err(|err| io_err(e.dest, err))?;
            e.installed = true;
        }
        Ok(())
    }
}

/// Undo a failed commit: restore old files, remove new ones, temporaries and created folders.
fn roll_back(entries: &mut [Entry], created: &[PathBuf]) {
    for e in entries.iter_mut() {
        if e.installed {
            if e.had_old {
                let _ = fs::rename(&e.old, e.dest);
            } else {
                let _ = fs::remove_file(e.dest);
            }
        }
        let _ = fs::remove_file(&e.tmp);
        let _ = fs::remove_file(&e.old);
    }
    for dir in created.iter().rev() {
        let _ = fs::remove_dir(dir);
    }
}

/// `mkdir -p dir`, remembering the folders created (outermost first).
fn create_folders(dir: &Path, created: &mut Vec<PathBuf>) -> Result<()> {
    let mut missing = Vec::new();
    let mut cur = Some(dir);
    while let Some(d) = cur.filter(|d| !d.as_os_str().is_empty()) {
        if fs::metadata(d).is_ok_and(|m| m.is_dir()) {
            break;
        }
        missing.push(d.to_path_buf());
        cur = d.parent();
    }
    for d in missing.into_iter().rev() {
        match fs::create_dir(&d) {
            Ok(()) => created.push(d),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && d.is_dir() => {}
            Err(e) => return Err(io_err(&d, e)),
        }
    }
    Ok(())
}

/// Create `path` (it must not exist) with `contents`.
fn write_new(path: &Path, contents: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let _ = fs::remove_file(path);
    let mut f = fs::OpenOptions::new().write(true).create_new(true).open(path)?;
    f.write_all(contents)?;
    f.flush()
}

/// `path` made absolute and lexically normalised (`a/./b/../c` is `a/c`), for comparing names.
fn normal(path: &Path) -> PathBuf {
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
    // Resolve the folder (symbolic links included) where it exists.
    match (out.parent().and_then(|p| fs::canonicalize(p).ok()), out.file_name()) {
        (Some(dir), Some(name)) => dir.join(name),
        _ => out,
    }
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

/// Block SIGINT, SIGTERM and SIGHUP in every thread and handle them in one
/// thread that waits for a commit in progress to finish or roll back, then
/// ends the process with status `128 + signal`. Call once, first thing in
/// `main`, before other threads start (they inherit the blocked mask).
pub fn install_signal_handling() {
    #[cfg(unix)]
    // SAFETY: plain libc calls on a local, zero-initialised signal set; the mask
    // is changed before any other thread exists.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        for s in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
            libc::sigaddset(&mut set, s);
        }
        if libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) != 0 {
            return;
        }
        let waiter = std::thread::Builder::new().name("kilc-signals".into()).spawn(move || loop {
            let mut sig: libc::c_int = 0;
            // SAFETY: `set` is a valid signal set owned by this thread.
            if libc::sigwait(&set, &mut sig) == 0 {
                let _guard = COMMIT.lock().unwrap_or_else(|e| e.into_inner());
                libc::_exit(128 + sig);
            }
        });
        if waiter.is_err() {
            libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
        }
    }
}
