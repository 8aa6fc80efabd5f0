//! The GPU tests' shared way to get a backend: skip visibly without an adapter,
//! fail instead when `KILC_REQUIRE_GPU=1` (CI).
use kilc::backend::gpu::{list_adapters, GpuBackend, GpuOptions};

/// A backend for `opts`, or `None` (with a visible skip line) when no adapter exists.
pub fn backend(opts: GpuOptions) -> Option<GpuBackend> {
    let required = std::env::var("KILC_REQUIRE_GPU").map(|v| v == "1").unwrap_or(false);
    if list_adapters().is_empty() {
        assert!(!required, "KILC_REQUIRE_GPU=1 but no GPU adapter was found");
        eprintln!("SKIPPED: no GPU adapter (install mesa-vulkan-drivers for lavapipe)");
        return None;
    }
    match GpuBackend::with_options(&opts) {
        Ok(b) => Some(b),
        Err(e) => panic!("an adapter exists but the GPU backend failed: {e}"),
    }
}
