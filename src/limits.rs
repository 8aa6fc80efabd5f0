//! Every size kilc takes from a file or the command line is bounded before
//! any work or allocation depends on it. The one table of these limits, with
//! the message a user sees, is in `docs/formats.md` ("Limits").
//!
//! Limits that belong to one reader stay next to it and are re-exported here
//! so that this module lists them all.

/// Largest trial log or reference file (CSV or MAT) read, in bytes (256 MiB).
pub const MAX_DATA_BYTES: u64 = 256 << 20;
/// Largest model, configuration, search space, experiment, plant set,
/// posterior or statistics file (TOML or JSON), and measured impulse
/// response (CSV), read, in bytes (64 MiB).
pub const MAX_TEXT_BYTES: u64 = 64 << 20;
/// Most samples of one trial, reference or measured impulse response.
pub const MAX_SAMPLES: usize = 10_000_000;
/// Highest order of a transfer function (coefficients past the leading one,
/// or zeros/poles) in a model file.
pub const MAX_MODEL_ORDER: usize = 200;
/// Largest FIR order (`n_ac`, `n_c`) of a configuration, posterior or statistics file.
pub const MAX_FIR_ORDER: usize = 5_000;
/// Most trials per method of an experiment (`simulate`'s `trials`).
pub const MAX_TRIALS: usize = 1_000;
/// Most trials (`--data` files and MAT columns together) of one command.
pub const MAX_DATA_TRIALS: usize = 10_000;
/// Most terms of a kernel sum.
pub const MAX_SUM_TERMS: usize = 16;
/// Most design points of a search space.
pub const MAX_DESIGN_POINTS: usize = 65_536;
/// Extra bytes a compressed MAT variable may inflate to beyond its declared
/// values (its header: flags, size, name, padding).
pub const MAT_HEADER_SLACK: usize = 64 << 10;
/// Largest magnitude of a finite value in a trial, reference or model
/// coefficient: beyond it the squares and products of the statistics overflow.
pub const MAX_MAGNITUDE: f64 = 1e100;
/// Smallest magnitude of a nonzero gain or leading coefficient in a model file.
pub const MIN_MAGNITUDE: f64 = 1e-100;

/// A count from a file checked against its limit: `Err(message)` names the limit.
pub fn check_count(value: u64, limit: u64) -> std::result::Result<usize, String> {
    if value > limit {
        return Err(format!("{value} is more than the limit of {limit}"));
    }
    usize::try_from(value).map_err(|_| format!("{value} is more than the limit of {limit}"))
}

/// Allocations from this size up get their own memory map, returned to the
/// system when freed (4 MiB; glibc's default threshold grows to 32 MiB, and
/// the per-thread heaps then keep every freed factor of a large structure).
pub const MMAP_THRESHOLD_BYTES: usize = 4 << 20;

/// Make freed large blocks go back to the system ([`MMAP_THRESHOLD_BYTES`]):
/// for a program's `main`, before its threads start (glibc only; elsewhere
/// nothing). Measured on corpus case 33 (N = 4586 x 2), 2 cores: peak
/// resident memory 1.46 GB without, 1.0 GB with; the printer tune's time
/// unchanged within its spread.
pub fn return_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets an allocator parameter; called before other threads allocate.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES as libc::c_int);
    }
}
