//! [`FolderLock`]: one writer per output folder.
use super::*;

/// A lock on an output folder, held until dropped: `flock` on a lock file in
/// this user's temporary folder, named by a digest of the folder's canonical
/// path (so that the folder itself need not exist yet, and nothing is added to it).
#[derive(Debug)]
pub struct FolderLock {
    pub(super) key: PathBuf,
    /// The open lock file (`None` where no lock file can be made: a read-only
    /// temporary folder; the run then goes on unlocked rather than refusing).
    #[allow(dead_code)]
    file: Option<fs::File>,
}

/// The canonical paths this process holds locks on (a second set of this
/// process may write into the same folder: `demo --results OUT/results.md`).
pub(super) static HELD: Mutex<Vec<(PathBuf, usize)>> = Mutex::new(Vec::new());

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
pub(super) fn lock_file_of(key: &Path) -> PathBuf {
    let h = crate::text::digest(key.as_os_str().as_encoded_bytes());
    #[cfg(unix)]
    // SAFETY: getuid has no preconditions.
    let user = unsafe { libc::getuid() }.to_string();
    #[cfg(not(unix))]
    let user = "user".to_string();
    std::env::temp_dir().join(format!("kilc-locks-{user}")).join(format!("{h}.lock"))
}
