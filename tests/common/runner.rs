//! The binary runner: `kilc-tune` spawned as a user runs it, with its exit
//! code and output captured. `KILC_TUNE_BIN=/path/to/kilc-tune` replaces the
//! binary (to show that a check fails on another build).
use std::ffi::OsStr;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The binary under test: `KILC_TUNE_BIN`, or the one cargo built (the
/// tests of `kilc-cli`, whose binary it is; the library's tests have none).
pub fn bin() -> String {
    match (std::env::var("KILC_TUNE_BIN"), option_env!("CARGO_BIN_EXE_kilc-tune")) {
        (Ok(path), _) => path,
        (Err(_), Some(path)) => path.to_string(),
        (Err(_), None) => panic!("no kilc-tune binary: run this test from the kilc-cli package, or set KILC_TUNE_BIN"),
    }
}

/// A command for the binary, without `RUST_BACKTRACE` (so a panic reads as a user sees it).
pub fn command() -> Command {
    let mut c = Command::new(bin());
    c.env_remove("RUST_BACKTRACE");
    c
}

/// What a finished run left: exit code (`None`: killed by a signal) and output.
#[derive(Debug)]
pub struct Run {
    /// The exit code.
    pub code: Option<i32>,
    /// Standard output, lossily decoded.
    pub stdout: String,
    /// Standard error, lossily decoded.
    pub stderr: String,
    /// Whether [`run_limited`] killed it at its time limit.
    pub timed_out: bool,
}

impl Run {
    /// The run of a finished process.
    pub fn from_output(o: &Output) -> Run {
        Run {
            code: o.status.code(),
            stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
            timed_out: false,
        }
    }
    /// Exit code 0.
    pub fn success(&self) -> bool {
        self.code == Some(0)
    }
}

/// Run the binary with `args` to its end.
pub fn run<S: AsRef<OsStr>>(args: &[S]) -> Run {
    Run::from_output(&command().args(args).output().expect("spawn kilc-tune"))
}

/// Run the binary with `args` in the folder `dir`.
pub fn run_in<S: AsRef<OsStr>>(args: &[S], dir: &Path) -> Run {
    Run::from_output(&command().args(args).current_dir(dir).output().expect("spawn kilc-tune"))
}

/// Run the binary with at most `limit` of wall-clock time and `mem_mib` MiB of address space.
pub fn run_limited(args: &[String], limit: Duration, mem_mib: u64) -> Run {
    let quoted: Vec<String> =
        std::iter::once(bin()).chain(args.iter().cloned()).map(|a| format!("'{}'", a.replace('\'', "'\\''"))).collect();
    let script = format!("ulimit -v {}; exec {}", mem_mib * 1024, quoted.join(" "));
    let mut child = Command::new("sh")
        .args(["-c", &script])
        .env_remove("RUST_BACKTRACE")
        .env("MALLOC_ARENA_MAX", "2")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn sh");
    let (o, e) = drain(&mut child);
    let t0 = Instant::now();
    let mut timed_out = false;
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if t0.elapsed() > limit {
            timed_out = true;
            let _ = child.kill();
            break child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    // Text that is not UTF-8 reads as empty, as `read_to_string` leaves it.
    let text = |h: std::thread::JoinHandle<Vec<u8>>| String::from_utf8(h.join().unwrap()).unwrap_or_default();
    Run { code: status.code(), stdout: text(o), stderr: text(e), timed_out }
}

/// Read a spawned child's piped stdout and stderr to their ends on two threads
/// (so that neither pipe fills while the caller waits for the child).
pub fn drain(child: &mut std::process::Child) -> (std::thread::JoinHandle<Vec<u8>>, std::thread::JoinHandle<Vec<u8>>) {
    let read = |mut r: Box<dyn std::io::Read + Send>| {
        std::thread::spawn(move || {
            let mut v = Vec::new();
            r.read_to_end(&mut v).ok();
            v
        })
    };
    let out: Box<dyn std::io::Read + Send> = Box::new(child.stdout.take().expect("piped stdout"));
    let err: Box<dyn std::io::Read + Send> = Box::new(child.stderr.take().expect("piped stderr"));
    (read(out), read(err))
}

/// A path as an argument string.
pub fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Assert that no case failed, listing the failures.
pub fn check_all(failures: Vec<String>) {
    assert!(failures.is_empty(), "{} case(s) failed:\n{}", failures.len(), failures.join("\n"));
}
