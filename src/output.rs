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

/// Refuse `dest` when it is one of the files this process has read.
fn check_not_input(dest: &Path) -> Result<()> {
    if let Some(input) = inputs_read().iter().find(|i| i.is(dest)) {
        return Err(refuse(
            dest,
            format!("is also an input of this command ({}); name another file for the output", input.shown.display()),
        ));
    }
    Ok(())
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

/// Write the journal of each scope folder: the process, the created folders
/// and each destination in that folder with what its rename does.
fn write_journals(scopes: &[PathBuf], entries: &[Entry], created: &[PathBuf], pid: u32) -> Result<()> {
    for scope in scopes {
        let base = normal_dir(scope);
        let mut text = format!("pid\t{pid}\n");
        for d in created {
            if let Ok(rel) = normal_dir(d).strip_prefix(&base) {
                text.push_str(&format!("mkdir\t{}\n", rel.display()));
            }
        }
        for e in entries.iter().filter(|e| normal_dir(&e.scope) == base) {
            let Ok(rel) = normal(&e.dest).strip_prefix(&base).map(Path::to_path_buf) else { continue };
            let step = match e.step {
                Step::Install => "install",
                Step::Remove => "remove",
            };
            text.push_str(&format!("{step}\t{}\t{}\n", u8::from(e.had_old), rel.display()));
        }
        if !text.contains("\ninstall\t") && !text.contains("\nremove\t") {
            continue;
        }
        let tmp = scope.join(format!("{JOURNAL}.{pid}.tmp"));
        write_new(&tmp, &mut Contents::Memory(text.into_bytes())).map_err(|e| io_err(&tmp, e))?;
        fs::rename(&tmp, scope.join(JOURNAL)).map_err(|e| io_err(&tmp, e))?;
    }
    Ok(())
}

fn remove_journals(scopes: &[PathBuf]) {
    for scope in scopes {
        let _ = fs::remove_file(scope.join(JOURNAL));
    }
}

/// Before a file is read: where its folder (or one of the two above it)
/// holds the journal of an unfinished commit, a killed run's commit is
/// rolled back there first (under the folder's lock), so that no reader sees
/// a half-replaced set; a folder another run is writing now is refused.
pub fn settle_before_read(path: &Path) -> Result<()> {
    let mut dir = path.parent();
    for _ in 0..3 {
        let Some(d) = dir else { break };
        let d = if d.as_os_str().is_empty() { Path::new(".") } else { d };
        if d.join(JOURNAL).exists() {
            let busy = || {
                KilcError::input(
                    path.display().to_string(),
                    format!(
                        "{} is being written by another kilc-tune run (its commit is not finished); read it once that run ends",
                        d.display()
                    ),
                )
            };
            // A commit of this very process (another thread) is not a killed one.
            let key = normal_dir(d);
            if HELD.lock().unwrap_or_else(|e| e.into_inner()).iter().any(|(k, _)| *k == key) {
                return Err(busy());
            }
            let lock = FolderLock::acquire(d).map_err(|_| busy())?;
            recover(d);
            drop(lock);
            return Ok(());
        }
        dir = d.parent();
    }
    Ok(())
}

/// Roll back the commit that a killed process left in `scope` (its journal),
/// restoring the previous set; the journal is then removed. Called with the
/// folder's lock held, so no live process owns the journal.
pub fn recover(scope: &Path) {
    let Ok(rd) = fs::read_dir(scope) else { return };
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name.starts_with(&format!("{JOURNAL}.")) && name.ends_with(".tmp") {
            let _ = fs::remove_file(e.path());
        }
    }
    let path = scope.join(JOURNAL);
    let Ok(text) = read_small(&path) else { return };
    let mut pid = None;
    let mut dirs = Vec::new();
    for line in text.lines() {
        let f: Vec<&str> = line.split('\t').collect();
        match f.as_slice() {
            ["pid", p] => pid = p.parse::<u32>().ok(),
            ["mkdir", rel] => dirs.push(scope.join(rel)),
            [step @ ("install" | "remove"), had_old, rel] if pid.is_some() && safe_relative(rel) => {
                let Some(pid) = pid else { continue };
                let dest = scope.join(rel);
                let (tmp, old) = (sibling(&dest, pid, "tmp"), sibling(&dest, pid, "old"));
                let had_old = *had_old == "1";
                let done = if *step == "install" { !tmp.exists() } else { had_old && !dest.exists() };
                let _ = fs::remove_file(&tmp);
                if done {
                    if had_old {
                        let _ = fs::rename(&old, &dest);
                    } else {
                        let _ = fs::remove_file(&dest);
                    }
                }
                let _ = fs::remove_file(&old);
            }
            _ => {}
        }
    }
    for d in dirs.iter().rev() {
        let _ = fs::remove_dir(d);
    }
    let _ = fs::remove_file(&path);
}

/// A journal's name of a file inside its folder (no `..`, not absolute).
fn safe_relative(rel: &str) -> bool {
    let p = Path::new(rel);
    !rel.is_empty() && p.components().all(|c| matches!(c, Component::Normal(_)))
}

/// Remove the folders inside `dir` that the removed files of the previous set leave empty.
fn remove_empty_folders(dir: &Path, entries: &[Entry]) {
    let top = normal_dir(dir);
    for e in entries.iter().filter(|e| e.step == Step::Remove) {
        let mut cur = e.dest.parent().map(Path::to_path_buf);
        while let Some(d) = cur {
            if normal_dir(&d) == top || !normal_dir(&d).starts_with(&top) || fs::remove_dir(&d).is_err() {
                break;
            }
            cur = d.parent().map(Path::to_path_buf);
        }
    }
}

/// A lock on an output folder, held until dropped: `flock` on a lock file in
/// this user's temporary folder, named by a digest of the folder's canonical
/// path (so that the folder itself need not exist yet, and nothing is added to it).
#[derive(Debug)]
pub struct FolderLock {
    key: PathBuf,
    /// The open lock file (`None` where no lock file can be made: a read-only
    /// temporary folder; the run then goes on unlocked rather than refusing).
    #[allow(dead_code)]
    file: Option<fs::File>,
}

/// The canonical paths this process holds locks on (a second set of this
/// process may write into the same folder: `demo --results OUT/results.md`).
static HELD: Mutex<Vec<(PathBuf, usize)>> = Mutex::new(Vec::new());

impl FolderLock {
    /// Lock `dir`; a folder another process holds is refused, naming that process.
    pub fn acquire(dir: &Path) -> Result<FolderLock> {
        let key = normal_dir(dir);
        let file = {
            let mut held = HELD.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(h) = held.iter_mut().find(|(k, _)| *k == key) {
                h.1 += 1;
                None
            } else {
                held.push((key.clone(), 1));
                Some(())
            }
        };
        let path = lock_file_of(&key);
        let release = |key: &Path| {
            let mut held = HELD.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(i) = held.iter().position(|(k, _)| k == key) {
                held[i].1 -= 1;
                if held[i].1 == 0 {
                    held.remove(i);
                }
            }
        };
        let open = || -> std::io::Result<fs::File> {
            if let Some(parent) = path.parent() {
                fs::create_dir_all(parent)?;
            }
            fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path)
        };
        let Ok(f) = open() else { return Ok(FolderLock { key, file: None }) };
        if file.is_none() {
            return Ok(FolderLock { key, file: Some(f) });
        }
        #[cfg(unix)]
        {
            use std::io::{Read, Seek, Write};
            use std::os::unix::io::AsRawFd;
            // SAFETY: flock on a file descriptor this function owns.
            let try_lock = || unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
            let holder = || {
                let mut who = String::new();
                let _ = (&f).take(64).read_to_string(&mut who);
                who.trim().parse::<u32>().ok()
            };
            let mut r = try_lock();
            // This process does not hold the folder (HELD said so), yet the
            // lock names it: a child being started by another thread of this
            // process inherited the descriptor of a lock just released, and
            // keeps it until its exec closes it. Wait for that (at most 2 s).
            let mut waits = 0;
            while r != 0 && waits < 400 && holder() == Some(std::process::id()) {
                std::thread::sleep(std::time::Duration::from_millis(5));
                let _ = (&f).seek(std::io::SeekFrom::Start(0));
                r = try_lock();
                waits += 1;
            }
            if r != 0 {
                release(&key);
                let _ = (&f).seek(std::io::SeekFrom::Start(0));
                let who = holder().map_or(String::new(), |p| format!(" (process {p})"));
                return Err(refuse(
                    dir,
                    format!("another kilc-tune run{who} is writing this output folder; wait for it to finish, or name another output"),
                ));
            }
            let mut g = &f;
            let _ = g.set_len(0).and_then(|()| g.seek(std::io::SeekFrom::Start(0))).and_then(|_| write!(g, "{}", std::process::id()));
        }
        Ok(FolderLock { key, file: Some(f) })
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        let mut held = HELD.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(i) = held.iter().position(|(k, _)| *k == self.key) {
            held[i].1 -= 1;
            if held[i].1 == 0 {
                held.remove(i);
            }
        }
        // Closing the file releases the flock.
    }
}

/// The lock file of a folder's canonical path.
fn lock_file_of(key: &Path) -> PathBuf {
    let h = crate::text::digest(key.as_os_str().as_encoded_bytes());
    #[cfg(unix)]
    // SAFETY: getuid has no preconditions.
    let user = unsafe { libc::getuid() }.to_string();
    #[cfg(not(unix))]
    let user = "user".to_string();
    std::env::temp_dir().join(format!("kilc-locks-{user}")).join(format!("{h}.lock"))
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

/// A folder made absolute and normalised, symbolic links resolved where it exists
/// (the nearest existing ancestor is resolved, the rest kept as named).
fn normal_dir(dir: &Path) -> PathBuf {
    let abs = normal(&dir.join("x"));
    abs.parent().map(Path::to_path_buf).unwrap_or(abs)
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
