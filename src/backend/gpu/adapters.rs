//! Adapter discovery: what wgpu finds, how it is described, which one is preferred.
use serde::Serialize;

/// One adapter as `devices --json` reports it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct AdapterInfo {
    /// Adapter name (`llvmpipe (LLVM 15.0.6, 256 bits)`, a GPU's product name).
    pub name: String,
    /// Graphics API backend (`vulkan`, `metal`, `dx12`, `gl`).
    pub backend: String,
    /// `discrete_gpu`, `integrated_gpu`, `virtual_gpu`, `cpu` or `other`.
    pub device_type: String,
    /// Whether the adapter offers 64-bit floats in shaders (`SHADER_F64`).
    pub f64: bool,
}

/// The `devices --json` document: `{"adapters": [...]}`.
#[derive(Debug, Clone, Serialize)]
pub struct AdapterList {
    /// All adapters found.
    pub adapters: Vec<AdapterInfo>,
}

fn device_type_name(t: wgpu::DeviceType) -> &'static str {
    match t {
        wgpu::DeviceType::DiscreteGpu => "discrete_gpu",
        wgpu::DeviceType::IntegratedGpu => "integrated_gpu",
        wgpu::DeviceType::VirtualGpu => "virtual_gpu",
        wgpu::DeviceType::Cpu => "cpu",
        wgpu::DeviceType::Other => "other",
    }
}

pub(super) fn describe(adapter: &wgpu::Adapter) -> AdapterInfo {
    let info = adapter.get_info();
    AdapterInfo {
        name: info.name,
        backend: info.backend.to_str().to_string(),
        device_type: device_type_name(info.device_type).to_string(),
        f64: adapter.features().contains(wgpu::Features::SHADER_F64),
    }
}

pub(super) fn instance() -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env())
}

pub(super) fn enumerate(instance: &wgpu::Instance) -> Vec<wgpu::Adapter> {
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
}

/// Every adapter wgpu finds on this machine (empty when there is none).
pub fn list_adapters() -> Vec<AdapterInfo> {
    // An adapter that two loaders (ICD files) both report is one device: listed once.
    let mut out: Vec<AdapterInfo> = Vec::new();
    for a in enumerate(&instance()).iter().map(describe) {
        if !out.iter().any(|b| b.name == a.name && b.backend == a.backend && b.device_type == a.device_type && b.f64 == a.f64) {
            out.push(a);
        }
    }
    out
}

/// The adapter-name filter from the environment: `KILC_ADAPTER`, else `WGPU_ADAPTER_NAME`.
pub fn adapter_filter_from_env() -> Option<String> {
    ["KILC_ADAPTER", "WGPU_ADAPTER_NAME"].iter().find_map(|v| std::env::var(v).ok().filter(|s| !s.trim().is_empty()))
}

/// Type preference: discrete, integrated, virtual, CPU, other.
pub(super) fn type_rank(t: &str) -> u8 {
    match t {
        "discrete_gpu" => 0,
        "integrated_gpu" => 1,
        "virtual_gpu" => 2,
        "cpu" => 3,
        _ => 4,
    }
}
