//! `kilc-tune devices`: the GPU adapters wgpu finds.
use crate::emit;
use anyhow::Result;

/// Arguments of `devices`.
#[derive(Debug, clap::Args)]
pub struct DevicesArgs {
    /// Print `{"adapters": [...]}`.
    #[arg(long)]
    json: bool,
}

/// List the adapters.
#[cfg(feature = "gpu")]
pub fn run(args: DevicesArgs) -> Result<()> {
    let list = kilc::backend::gpu::AdapterList { adapters: kilc::backend::gpu::list_adapters() };
    if args.json {
        emit(&serde_json::to_string(&list)?)?;
    } else if list.adapters.is_empty() {
        emit("no GPU adapter found (on Debian, `apt-get install mesa-vulkan-drivers libvulkan1` gives the software adapter lavapipe)")?;
    } else {
        for a in &list.adapters {
            emit(&format!("{} ({}, {}, f64: {})", a.name, a.backend, a.device_type, if a.f64 { "yes" } else { "no" }))?;
        }
    }
    Ok(())
}

/// In a build without the `gpu` feature: no adapters, and why.
#[cfg(not(feature = "gpu"))]
pub fn run(args: DevicesArgs) -> Result<()> {
    if args.json {
        emit(r#"{"adapters": [], "note": "built without the gpu feature"}"#)
    } else {
        emit("no GPU backend: kilc-tune was built without its `gpu` feature")
    }
}
