//! The GPU tests' shared way to get a backend: skip visibly without an adapter
//! (or without `SHADER_F64` where a test needs it), fail instead when
//! `KILC_REQUIRE_GPU=1` (CI, lavapipe).
use kilc::backend::gpu::{list_adapters, GpuBackend, GpuOptions};
use kilc::backend::EvidenceBackend;

/// Whether the environment insists on a GPU adapter (`KILC_REQUIRE_GPU=1`).
pub fn required() -> bool {
    std::env::var("KILC_REQUIRE_GPU").map(|v| v == "1").unwrap_or(false)
}

/// A backend for `opts`, or `None` (with a visible skip line) when no adapter exists.
pub fn backend(opts: GpuOptions) -> Option<GpuBackend> {
    if list_adapters().is_empty() {
        assert!(!required(), "KILC_REQUIRE_GPU=1 but no GPU adapter was found");
        eprintln!("SKIPPED: no GPU adapter (install mesa-vulkan-drivers for lavapipe)");
        return None;
    }
    match GpuBackend::with_options(&opts) {
        Ok(b) => Some(b),
        Err(e) => panic!("an adapter exists but the GPU backend failed: {e}"),
    }
}

/// A backend for `opts` that runs in f64, or `None` with a visible skip line
/// (no adapter, or no adapter with `SHADER_F64`); with `KILC_REQUIRE_GPU=1`
/// either case fails the test.
pub fn f64_backend_with(opts: GpuOptions) -> Option<GpuBackend> {
    let gpu = backend(opts)?;
    if gpu.precision() != "f64" {
        assert!(!required(), "KILC_REQUIRE_GPU=1 but adapter {} lacks SHADER_F64", gpu.adapter().name);
        eprintln!("SKIPPED: adapter {} lacks SHADER_F64 (this test needs f64)", gpu.adapter().name);
        return None;
    }
    Some(gpu)
}

/// The f64 backend on the adapter `KILC_ADAPTER` names (or the best one).
pub fn f64_backend() -> Option<GpuBackend> {
    f64_backend_with(GpuOptions { adapter: std::env::var("KILC_ADAPTER").ok(), ..Default::default() })
}
