//! Staged, all-or-nothing output sets: what every command writes goes through
//! an [`OutputSet`].
//!
//! A command stages its files ([`OutputSet::write`], in memory, or
//! [`OutputSet::write_spooled`], to an unnamed temporary file) and commits them
//! together at the end ([`OutputSet::commit`]):
//!
//! 1. every destination is checked before the work ([`OutputSet::for_folder`],
//!    [`OutputSet::expect`]) and again at the commit: it must be a regular file
//!    or absent (a symbolic link, FIFO, socket, device or folder is refused),
//!    named once, not the same file as one of the command's inputs (canonical
//!    path, or device and inode), and every existing folder on its way must be
//!    a folder;
//! 2. the folder of every destination is locked ([`FolderLock`]: `flock` on a
//!    lock file of this user's temporary folder, keyed by the folder's canonical
//!    path), so that a second writer is refused with a message naming the first;
//! 3. a commit that a `kill -9` interrupted is rolled back from its journal
//!    (`.kilc-journal` in the folder) as soon as the folder is locked again,
//!    and stale temporaries `.NAME.PID.tmp` / `.NAME.PID.old` of a process that
//!    no longer runs are removed;
//! 4. missing folders are created (the one rule for every command: missing
//!    parent folders of an output are created, like `mkdir -p`, at commit
//!    time and removed again if the commit fails);
//! 5. every file is written to a temporary `.NAME.PID.tmp` in its destination's
//!    folder, existing destinations are hard-linked to `.NAME.PID.old`, the
//!    journal is written, all temporaries are renamed into place in one pass,
//!    and the journal is removed (the commit point);
//! 6. a set that owns its folder ([`OutputSet::for_folder`]: `tune`, `robust`,
//!    `simulate`, `demo`) lists its files in `DIR/.kilc-set`; the files of the
//!    previous set that the new one does not write (the figures of a run
//!    with plots, before a run with `--no-plots`) are removed in the same
//!    journalled pass, so the folder holds one run's set, whole. Files the
//!    user put there are never touched;
//! 7. a failure at any step undoes the earlier ones: the previous files come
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

mod destinations;
mod journal;
mod lock;

pub use destinations::{check_file_destination, check_folder_destination, inputs_read, record_input, InputFile};
use destinations::{check_not_input, normal, normal_dir};
pub use journal::{recover, settle_before_read, sweep_stale};
use journal::{remove_empty_folders, remove_journals, write_journals};
pub use lock::FolderLock;

/// Held for the whole of a commit; the signal thread takes it before exiting,
/// so an interrupt never lands between the first and the last rename.
static COMMIT: Mutex<()> = Mutex::new(());

/// Files staged in memory, committed together by [`OutputSet::commit`].
/// Dropping an uncommitted set writes nothing.
#[derive(Debug, Default)]
pub struct OutputSet {
    staged: Vec<(PathBuf, Contents)>,
    fail_rename_at: Option<usize>,
    /// The folder this set owns whole ([`OutputSet::for_folder`]).
    owned: Option<PathBuf>,
    /// The folders locked so far (one lock per folder).
    locks: Vec<FolderLock>,
}

/// What a staged file holds.
#[derive(Debug)]
enum Contents {
    /// Bytes in memory.
    Memory(Vec<u8>),
    /// An unnamed temporary file (removed by the system when the process ends).
    Spool(fs::File),
}

/// Name of the list of an owned folder's files.
pub const MANIFEST: &str = ".kilc-set";
/// Name of the journal of a commit in progress.
pub const JOURNAL: &str = ".kilc-journal";

/// What a journalled step does to a destination.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    /// Rename the temporary into place.
    Install,
    /// Remove a file of the previous set.
    Remove,
}

/// A file of a commit in progress.
struct Entry {
    dest: PathBuf,
    tmp: PathBuf,
    old: PathBuf,
    step: Step,
    /// The folder whose lock and journal cover it.
    scope: PathBuf,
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

impl OutputSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// A set that owns the folder `dir` whole, prepared before any work: `dir`
    /// is checked ([`check_folder_destination`]) and locked (a second writer is
    /// refused), an interrupted commit into it is rolled back, and the names of
    /// the previous set must still be regular files. At the commit, files of the
    /// previous set that this one does not write are removed.
    pub fn for_folder(dir: &Path) -> Result<OutputSet> {
        check_folder_destination(dir)?;
        let mut set = OutputSet { owned: Some(dir.to_path_buf()), ..Self::default() };
        set.lock(dir)?;
        for rel in read_manifest(dir) {
            check_file_destination(&dir.join(&rel))?;
        }
        test_kill("locked");
        Ok(set)
    }

    /// Check, before the work, a destination this set will write: the checks
    /// of the commit (type, folders on the way, not an input read so far), and
    /// the lock of its folder.
    pub fn expect(&mut self, path: &Path) -> Result<()> {
        check_file_destination(path)?;
        check_not_input(path)?;
        let scope = self.scope_of(path);
        self.lock(&scope)
    }

    /// Stage `contents` for `path`; nothing is written before [`OutputSet::commit`].
    /// The same file staged again with the same contents (`demo --results OUT/results.md`)
    /// is written once; with other contents the commit refuses it.
    pub fn write(&mut self, path: &Path, contents: &[u8]) -> Result<()> {
        check_file_destination(path)?;
        let key = normal(path);
        if self.staged.iter().any(|(p, c)| matches!(c, Contents::Memory(c) if c == contents) && normal(p) == key) {
            return Ok(());
        }
        self.staged.push((path.to_path_buf(), Contents::Memory(contents.to_vec())));
        Ok(())
    }

    /// Stage `contents` for `path` in an unnamed temporary file, so that the
    /// memory it took is free again (a long simulation writes each trial as it
    /// is done); the file appears at `path` with the rest of the set at the
    /// commit, and nothing is left anywhere if the process ends before.
    pub fn write_spooled(&mut self, path: &Path, contents: &[u8]) -> Result<()> {
        use std::io::Write;
        check_file_destination(path)?;
        let mut f = spool_file().map_err(|e| io_err(path, e))?;
        f.write_all(contents).map_err(|e| io_err(path, e))?;
        self.staged.push((path.to_path_buf(), Contents::Spool(f)));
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

    /// The folder whose lock and journal cover `dest`: the owned folder for the
    /// files inside it, else the destination's own folder.
    fn scope_of(&self, dest: &Path) -> PathBuf {
        if let Some(dir) = &self.owned {
            let (d, n) = (normal_dir(dir), normal(dest));
            if n.starts_with(&d) {
                return dir.clone();
            }
        }
        folder_of(dest).to_path_buf()
    }

    /// Lock `scope` (once per set) and roll back an interrupted commit there.
    fn lock(&mut self, scope: &Path) -> Result<()> {
        let key = normal_dir(scope);
        if self.locks.iter().any(|l| l.key == key) {
            return Ok(());
        }
        let lock = FolderLock::acquire(scope)?;
        recover(scope);
        self.locks.push(lock);
        Ok(())
    }

    /// Check every destination (see the module documentation).
    fn check(&self) -> Result<()> {
        let mut seen: Vec<PathBuf> = Vec::new();
        for (dest, _) in &self.staged {
            check_file_destination(dest)?;
            let key = normal(dest);
            if seen.contains(&key) {
                return Err(refuse(dest, "is named for two outputs of this command (give each output its own file)"));
            }
            check_not_input(dest)?;
            seen.push(key);
        }
        Ok(())
    }

    /// Write every staged file, all or nothing (see the module documentation).
    pub fn commit(mut self) -> Result<()> {
        self.check()?;
        let scopes: Vec<PathBuf> = {
            let mut v: Vec<PathBuf> = self.staged.iter().map(|(d, _)| self.scope_of(d)).collect();
            v.extend(self.owned.clone());
            v.sort_by_key(|d| normal_dir(d));
            v.dedup_by_key(|d| normal_dir(d));
            v
        };
        for scope in &scopes {
            self.lock(scope)?;
        }
        for (dest, _) in &self.staged {
            sweep_stale(dest);
        }
        let pid = std::process::id();
        let entry = |dest: &Path, step: Step| Entry {
            scope: self.scope_of(dest),
            dest: dest.to_path_buf(),
            tmp: sibling(dest, pid, "tmp"),
            old: sibling(dest, pid, "old"),
            step,
            had_old: false,
            installed: false,
        };
        let mut entries: Vec<Entry> = self.staged.iter().map(|(dest, _)| entry(dest, Step::Install)).collect();
        let mut manifest = None;
        if let Some(dir) = &self.owned {
            // The manifest right after the staged files, then the stale files of the previous set.
            let written: Vec<PathBuf> = self.staged.iter().filter_map(|(d, _)| relative_to(dir, d)).collect();
            let mut text: String = written.iter().map(|r| format!("{}\n", r.display())).collect();
            if text.is_empty() {
                text.push('\n');
            }
            let m = dir.join(MANIFEST);
            check_file_destination(&m)?;
            entries.push(entry(&m, Step::Install));
            manifest = Some(text.into_bytes());
            for rel in read_manifest(dir) {
                let p = dir.join(&rel);
                if !written.contains(&rel) && fs::symlink_metadata(&p).is_ok_and(|m| m.is_file()) {
                    entries.push(entry(&p, Step::Remove));
                }
            }
        }
        let _guard = COMMIT.lock().unwrap_or_else(|e| e.into_inner());
        let mut created: Vec<PathBuf> = Vec::new();
        let result = self.stage_all(&mut entries, manifest.as_deref(), &mut created);
        let result = result.and_then(|()| write_journals(&scopes, &entries, &created, pid));
        let result = result.and_then(|()| self.rename_all(&mut entries));
        if result.is_err() {
            roll_back(&mut entries);
            remove_journals(&scopes);
            for dir in created.iter().rev() {
                let _ = fs::remove_dir(dir);
            }
        } else {
            // The commit point: from here on the new set stands.
            remove_journals(&scopes);
            for e in &entries {
                let _ = fs::remove_file(&e.old);
            }
            if let Some(dir) = &self.owned {
                remove_empty_folders(dir, &entries);
            }
        }
        result
    }

    /// Create missing folders, write the temporaries and link the old files.
    fn stage_all(&mut self, entries: &mut [Entry], manifest: Option<&[u8]>, created: &mut Vec<PathBuf>) -> Result<()> {
        let n = self.staged.len();
        for (k, e) in entries.iter_mut().enumerate() {
            if e.step == Step::Install {
                create_folders(folder_of(&e.dest), created)?;
                let written = match self.staged.get_mut(k) {
                    Some((_, contents)) => write_new(&e.tmp, contents),
                    None if k == n => write_new(&e.tmp, &mut Contents::Memory(manifest.unwrap_or_default().to_vec())),
                    None => Ok(()),
                };
                written.map_err(|err| io_err(&e.dest, err))?;
            }
            if fs::symlink_metadata(&e.dest).is_ok_and(|m| m.is_file()) {
                let _ = fs::remove_file(&e.old);
                if fs::hard_link(&e.dest, &e.old).is_err() {
                    fs::copy(&e.dest, &e.old).map_err(|err| io_err(&e.dest, err))?;
                }
                e.had_old = true;
            }
        }
        Ok(())
    }

    /// Rename every temporary into place (and remove the stale files), in one pass.
    fn rename_all(&self, entries: &mut [Entry]) -> Result<()> {
        test_kill("rename:0");
        for (k, e) in entries.iter_mut().enumerate() {
            // A destination replaced meanwhile by something that is not a file is not overwritten.
            check_file_destination(&e.dest)?;
            if self.fail_rename_at == Some(k) {
                return Err(io_err(&e.dest, std::io::Error::other("injected rename failure")));
            }
            match e.step {
                Step::Install => fs::rename(&e.tmp, &e.dest).map_err(|err| io_err(&e.dest, err))?,
                Step::Remove => {
                    if e.had_old {
                        fs::remove_file(&e.dest).map_err(|err| io_err(&e.dest, err))?;
                    }
                }
            }
            e.installed = true;
            test_kill(&format!("rename:{}", k + 1));
        }
        Ok(())
    }
}

/// End the process at once (as `kill -9` would) where the test hook
/// `KILC_TEST_KILL_AT` names this point (`locked`, `rename:K`): the tests of
/// the recovery stop a commit at each of its renames this way.
fn test_kill(point: &str) {
    if std::env::var("KILC_TEST_KILL_AT").is_ok_and(|v| v == point) {
        #[cfg(unix)]
        // SAFETY: sends SIGKILL to this process; nothing runs after it.
        unsafe {
            libc::kill(libc::getpid(), libc::SIGKILL);
        }
        std::process::abort();
    }
}

/// An unnamed temporary file (created in the temporary folder and unlinked at once).
fn spool_file() -> std::io::Result<fs::File> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let dir = std::env::temp_dir();
    loop {
        let p = dir.join(format!(".kilc-spool.{}.{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed)));
        match fs::OpenOptions::new().read(true).write(true).create_new(true).open(&p) {
            Ok(f) => {
                let _ = fs::remove_file(&p);
                return Ok(f);
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
}

/// `dest` relative to `dir` (both normalised), when it lies inside it.
fn relative_to(dir: &Path, dest: &Path) -> Option<PathBuf> {
    normal(dest).strip_prefix(normal_dir(dir)).ok().map(Path::to_path_buf)
}

/// The files of the previous set of an owned folder (its manifest); names that
/// would leave the folder are ignored.
fn read_manifest(dir: &Path) -> Vec<PathBuf> {
    let Ok(text) = read_small(&dir.join(MANIFEST)) else { return vec![] };
    text.lines()
        .map(PathBuf::from)
        .filter(|p| !p.as_os_str().is_empty() && p.components().all(|c| matches!(c, Component::Normal(_))))
        .collect()
}

/// A small bookkeeping file of kilc's (manifest, journal), read with a size cap.
fn read_small(path: &Path) -> std::io::Result<String> {
    use std::io::Read;
    let mut text = String::new();
    fs::File::open(path)?.take(16 << 20).read_to_string(&mut text)?;
    Ok(text)
}

/// Undo a failed commit: restore old files, remove new ones and temporaries
/// (the caller then removes the journals and the created folders).
fn roll_back(entries: &mut [Entry]) {
    for e in entries.iter_mut() {
        if e.installed {
            if e.had_old {
                let _ = fs::rename(&e.old, &e.dest);
            } else if e.step == Step::Install {
                let _ = fs::remove_file(&e.dest);
            }
        }
        let _ = fs::remove_file(&e.tmp);
        let _ = fs::remove_file(&e.old);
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
fn write_new(path: &Path, contents: &mut Contents) -> std::io::Result<()> {
    use std::io::{Seek, Write};
    let _ = fs::remove_file(path);
    let mut f = fs::OpenOptions::new().write(true).create_new(true).open(path)?;
    match contents {
        Contents::Memory(bytes) => f.write_all(bytes)?,
        Contents::Spool(src) => {
            src.seek(std::io::SeekFrom::Start(0))?;
            std::io::copy(src, &mut f)?;
        }
    }
    f.flush()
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
