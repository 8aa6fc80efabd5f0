//! The journal of a commit in progress, the recovery of an interrupted one,
//! and the sweep of stale temporaries.
use super::lock::HELD;
use super::*;

/// Whether the process `pid` is running (unknown counts as running).
pub(super) fn alive(pid: u32) -> bool {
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

/// Write the journal of each scope folder: the process, the created folders
/// and each destination in that folder with what its rename does.
pub(super) fn write_journals(scopes: &[PathBuf], entries: &[Entry], created: &[PathBuf], pid: u32) -> Result<()> {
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

pub(super) fn remove_journals(scopes: &[PathBuf]) {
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
pub(super) fn safe_relative(rel: &str) -> bool {
    let p = Path::new(rel);
    !rel.is_empty() && p.components().all(|c| matches!(c, Component::Normal(_)))
}

/// Remove the folders inside `dir` that the removed files of the previous set leave empty.
pub(super) fn remove_empty_folders(dir: &Path, entries: &[Entry]) {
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
