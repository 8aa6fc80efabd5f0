//! `kilc-tune devices`: the GPU adapters wgpu finds.
use super::emit;
use anyhow::Result;

/// Arguments of `devices`.
#[derive(Debug, clap::Args)]
pub struct DevicesArgs {
    /// Print `{"adapters": [...]}`.
    #[arg(long)]
    json: bool,
}

/// List the adapters.
pub fn run(args: DevicesArgs) -> Result<()> {
    let list = crate::backend::gpu::AdapterList { adapters: crate::backend::gpu::list_adapters() };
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
