//! The wgpu evidence backend: batches of candidates evaluated by WGSL compute
//! shaders (`shaders/evidence.wgsl`), one workgroup per candidate.
//!
//! Per candidate the GPU forms `B = R_Phi D W` and triangularises
//! `[[B, r_y], [I_m, 0]]` exactly as [`crate::evidence::Prepared::profiled`]
//! does on the CPU; the host turns the pivots and the residual into the
//! profiled log evidence. `W` is built in the shader for TC and DC kernels
//! (closed form, 12 numbers per candidate) and packed by the host for every
//! other family (OBF, SS, identity).
//!
//! Statistics are uploaded once per layout and cached (keyed by layout and a
//! fingerprint of the data). A batch is one submission: candidates are
//! grouped by structure, chunked to the adapter's buffer limits, and read
//! back once.
//!
//! Adapters without `SHADER_F64` run the same shader in f32 on the
//! normalised statistics; the best candidates of each batch are then
//! re-evaluated on the CPU in f64 (see [`GpuOptions::verify_top`]).

use super::{cpu, Evaluation, EvidenceBackend, StatsBank};
use crate::error::{KilcError, Result};
use crate::evidence::{Prepared, PriorFactor};
use crate::kernel::{self, KernelSpec};
use crate::tune::candidate::{Candidate, Template};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::hash::{Hash, Hasher};
use std::sync::Mutex;
use wgpu::util::DeviceExt;

pub mod lifted;

/// WGSL source of the evidence shader (f64; the f32 variant is derived from it).
pub const EVIDENCE_WGSL: &str = include_str!("../../../shaders/evidence.wgsl");

/// Workgroups per dispatch dimension used by the host (the WebGPU minimum limit).
const MAX_GROUPS: usize = 65535;
/// Upper bound on any one buffer this backend allocates (bytes).
const MAX_BUFFER_BYTES: u64 = 256 << 20;
/// Statistics kept on the device before the cache is flushed.
const MAX_CACHED_STATS: usize = 64;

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

fn describe(adapter: &wgpu::Adapter) -> AdapterInfo {
    let info = adapter.get_info();
    AdapterInfo {
        name: info.name,
        backend: info.backend.to_str().to_string(),
        device_type: device_type_name(info.device_type).to_string(),
        f64: adapter.features().contains(wgpu::Features::SHADER_F64),
    }
}

fn instance() -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env())
}

fn enumerate(instance: &wgpu::Instance) -> Vec<wgpu::Adapter> {
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
}

/// Every adapter wgpu finds on this machine (empty when there is none).
pub fn list_adapters() -> Vec<AdapterInfo> {
    enumerate(&instance()).iter().map(describe).collect()
}

/// The adapter-name filter from the environment: `KILC_ADAPTER`, else `WGPU_ADAPTER_NAME`.
pub fn adapter_filter_from_env() -> Option<String> {
    ["KILC_ADAPTER", "WGPU_ADAPTER_NAME"].iter().find_map(|v| std::env::var(v).ok().filter(|s| !s.trim().is_empty()))
}

/// Options of [`GpuBackend::with_options`].
#[derive(Debug, Clone, PartialEq)]
pub struct GpuOptions {
    /// Case-insensitive substring of the adapter name to use (None: best adapter).
    pub adapter: Option<String>,
    /// Run in f32 even where the adapter offers f64 (testing the f32 path).
    pub force_f32: bool,
    /// In f32, how many of the best candidates of a batch are re-evaluated on the CPU in f64.
    pub verify_top: usize,
    /// Cap on any one device buffer in bytes (None: the adapter's limits, at most 256 MiB);
    /// a small cap forces many chunks per batch.
    pub max_buffer_bytes: Option<u64>,
}

impl Default for GpuOptions {
    fn default() -> Self {
        GpuOptions { adapter: None, force_f32: false, verify_top: 8, max_buffer_bytes: None }
    }
}

impl GpuOptions {
    /// Options from the environment: `KILC_ADAPTER` / `WGPU_ADAPTER_NAME`, and
    /// `KILC_GPU_F32=1` to force f32.
    pub fn from_env() -> Self {
        let force_f32 = std::env::var("KILC_GPU_F32").map(|v| v == "1" || v.eq_ignore_ascii_case("true")).unwrap_or(false);
        GpuOptions { adapter: adapter_filter_from_env(), force_f32, ..Default::default() }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Precision {
    F64,
    F32,
}

impl Precision {
    fn bytes(self) -> u64 {
        match self {
            Precision::F64 => 8,
            Precision::F32 => 4,
        }
    }
    fn encode(self, data: &[f64]) -> Vec<u8> {
        match self {
            Precision::F64 => bytemuck::cast_slice(data).to_vec(),
            Precision::F32 => {
                let v: Vec<f32> = data.iter().map(|&x| x as f32).collect();
                bytemuck::cast_slice(&v).to_vec()
            }
        }
    }
    fn decode(self, bytes: &[u8]) -> Vec<f64> {
        match self {
            Precision::F64 => bytemuck::pod_collect_to_vec::<u8, f64>(bytes),
            Precision::F32 => bytemuck::pod_collect_to_vec::<u8, f32>(bytes).into_iter().map(f64::from).collect(),
        }
    }
}

/// Uniform block of the shader (must match `Params` in `evidence.wgsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    k: u32,
    p: u32,
    m: u32,
    upper: u32,
    mode: u32,
    n_ac: u32,
    n_c: u32,
    n_cand: u32,
    stride: u32,
    pad: [u32; 3],
}

/// Candidates sharing one dispatch shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
struct GroupKey {
    n_ac: usize,
    n_c: usize,
    /// 0: host-packed `D W`; 1: TC/DC closed form in the shader.
    mode: u32,
    m: usize,
    upper: bool,
}

struct Job {
    index: usize,
    data: Vec<f64>,
}

/// Numbers per candidate in closed-form mode.
const CLOSED_LEN: usize = 12;

#[derive(Default)]
struct State {
    stats: HashMap<(usize, usize, u64), wgpu::Buffer>,
    scratch: Option<wgpu::Buffer>,
}

/// The entry points of `evidence.wgsl`.
struct Pipelines {
    form_w: wgpu::ComputePipeline,
    form_m: wgpu::ComputePipeline,
    step: wgpu::ComputePipeline,
    residual: wgpu::ComputePipeline,
}

/// Evidence backend on a wgpu adapter (Vulkan, Metal, DX12).
pub struct GpuBackend {
    info: AdapterInfo,
    precision: Precision,
    verify_top: usize,
    device: wgpu::Device,
    queue: wgpu::Queue,
    layout: wgpu::BindGroupLayout,
    pipelines: Pipelines,
    max_binding: u64,
    step_align: u64,
    state: Mutex<State>,
}

impl std::fmt::Debug for GpuBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuBackend").field("adapter", &self.info).field("precision", &self.precision).finish()
    }
}

impl GpuBackend {
    /// Submit `enc`, check the validation and out-of-memory scopes pushed before it
    /// was recorded (errors name `what`), wait for the queue, and decode the mapped
    /// bytes of `staging` with `decode`.
    pub(crate) fn submit_and_read<T>(
        &self,
        enc: wgpu::CommandEncoder,
        staging: &wgpu::Buffer,
        scope_v: wgpu::ErrorScopeGuard,
        scope_m: wgpu::ErrorScopeGuard,
        what: &str,
        decode: impl FnOnce(&[u8]) -> T,
    ) -> Result<T> {
        let index = self.queue.submit([enc.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        let oom = pollster::block_on(scope_m.pop());
        let invalid = pollster::block_on(scope_v.pop());
        if let Some(e) = invalid.or(oom) {
            return Err(KilcError::numerical(what, format!("{}: {e}", self.info.name)));
        }
        self.device
            .poll(wgpu::PollType::Wait { submission_index: Some(index), timeout: None })
            .map_err(|e| device_error(format!("waiting for {}: {e}", self.info.name)))?;
        rx.recv()
            .map_err(|_| device_error("read-back callback dropped"))?
            .map_err(|e| device_error(format!("read-back from {} failed: {e}", self.info.name)))?;
        let value = {
            let view = staging.get_mapped_range(..).map_err(|e| device_error(format!("read-back mapping: {e}")))?;
            decode(&view)
        };
        staging.unmap();
        Ok(value)
    }
}

fn device_error(reason: impl Into<String>) -> KilcError {
    KilcError::numerical("gpu backend", reason)
}

/// Type preference: discrete, integrated, virtual, CPU, other.
fn type_rank(t: &str) -> u8 {
    match t {
        "discrete_gpu" => 0,
        "integrated_gpu" => 1,
        "virtual_gpu" => 2,
        "cpu" => 3,
        _ => 4,
    }
}

impl GpuBackend {
    /// The best adapter, honouring `KILC_ADAPTER` / `WGPU_ADAPTER_NAME` and `KILC_GPU_F32`.
    ///
    /// Prefers adapters with `SHADER_F64`, then discrete over integrated over
    /// software adapters. Errors (listing what was found) when no adapter
    /// matches.
    pub fn new() -> Result<GpuBackend> {
        Self::with_options(&GpuOptions::from_env())
    }

    /// Build on the adapter the options select.
    pub fn with_options(opts: &GpuOptions) -> Result<GpuBackend> {
        let instance = instance();
        let adapters = enumerate(&instance);
        let infos: Vec<AdapterInfo> = adapters.iter().map(describe).collect();
        let found = if infos.is_empty() {
            "none found".to_string()
        } else {
            infos.iter().map(|i| format!("{} ({}, {}, f64 {})", i.name, i.backend, i.device_type, i.f64)).collect::<Vec<_>>().join("; ")
        };
        let wanted = opts.adapter.as_ref().map(|s| s.to_lowercase());
        let mut pick: Vec<usize> =
            (0..adapters.len()).filter(|&i| wanted.as_ref().is_none_or(|w| infos[i].name.to_lowercase().contains(w))).collect();
        if pick.is_empty() {
            let what = match &opts.adapter {
                Some(w) => format!("an adapter whose name contains {w:?} (KILC_ADAPTER / WGPU_ADAPTER_NAME)"),
                None => "any Vulkan, Metal or DX12 adapter".to_string(),
            };
            return Err(device_error(format!(
                "no GPU adapter: looked for {what}, adapters: {found} (on Linux without a GPU install Mesa's lavapipe, Debian package mesa-vulkan-drivers)"
            )));
        }
        pick.sort_by_key(|&i| (!infos[i].f64, type_rank(&infos[i].device_type)));
        let chosen = pick[0];
        let adapter = &adapters[chosen];
        let info = infos[chosen].clone();
        let precision = if info.f64 && !opts.force_f32 { Precision::F64 } else { Precision::F32 };
        let limits = adapter.limits();
        let features = if precision == Precision::F64 { wgpu::Features::SHADER_F64 } else { wgpu::Features::empty() };
        let desc = wgpu::DeviceDescriptor {
            label: Some("kilc evidence"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc))
            .map_err(|e| device_error(format!("cannot open adapter {}: {e}", info.name)))?;
        let max_binding =
            limits.max_storage_buffer_binding_size.min(limits.max_buffer_size).min(opts.max_buffer_bytes.unwrap_or(MAX_BUFFER_BYTES));
        let source = match precision {
            Precision::F64 => EVIDENCE_WGSL.to_string(),
            Precision::F32 => EVIDENCE_WGSL.replace("alias real = f64;", "alias real = f32;"),
        };
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("evidence.wgsl"),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let storage = |binding: u32, read_only: bool| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("evidence"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                storage(1, true),
                storage(2, true),
                storage(3, false),
                storage(4, false),
                wgpu::BindGroupLayoutEntry {
                    binding: 5,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: true,
                        min_binding_size: wgpu::BufferSize::new(16),
                    },
                    count: None,
                },
            ],
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("evidence"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let make = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pl),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let pipelines = Pipelines { form_w: make("form_w"), form_m: make("form_m"), step: make("step"), residual: make("residual") };
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(device_error(format!("evidence shader rejected on {}: {e}", info.name)));
        }
        Ok(GpuBackend {
            info,
            precision,
            verify_top: opts.verify_top,
            device,
            queue,
            layout,
            pipelines,
            max_binding,
            step_align: (limits.min_uniform_buffer_offset_alignment as u64).max(16),
            state: Mutex::new(State::default()),
        })
    }

    /// The adapter this backend runs on.
    pub fn adapter(&self) -> &AdapterInfo {
        &self.info
    }

    /// Pack one candidate: its group and its per-candidate data.
    fn pack(&self, bank: &StatsBank, templates: &[Template], cand: &Candidate) -> Result<(GroupKey, Vec<f64>)> {
        let t = templates.get(cand.template).ok_or_else(|| {
            KilcError::numerical("tuner", format!("candidate refers to template {} of {}", cand.template, templates.len()))
        })?;
        let prepared = bank
            .get(t.layout)
            .ok_or_else(|| KilcError::numerical("tuner", format!("no statistics for n_ac {} n_c {}", t.layout.n_ac, t.layout.n_c)))?;
        let (k, p) = (prepared.k, prepared.p);
        let cfg = t.ratio_config(&cand.x);
        let too_wide = |m: usize| KilcError::numerical("evidence", format!("{m} factor columns need more than {k} rows of statistics"));
        if let Some(layout) = cfg.fir() {
            let closed = match cfg.kernel {
                KernelSpec::Tc { lambda_c, beta_c, lambda_ac, beta_ac } => {
                    let side = |l: f64, b: f64| [l.sqrt(), b.sqrt(), b.sqrt(), (1.0 - b).sqrt()];
                    Some((side(lambda_c, beta_c), side(lambda_ac, beta_ac)))
                }
                KernelSpec::Dc { lambda_c, beta_c, rho_c, lambda_ac, beta_ac, rho_ac } => {
                    let side = |l: f64, b: f64, r: f64| [l.sqrt(), b.sqrt(), r, (1.0 - r * r).sqrt()];
                    Some((side(lambda_c, beta_c, rho_c), side(lambda_ac, beta_ac, rho_ac)))
                }
                _ => None,
            };
            if let Some((c, a)) = closed {
                kernel::build(&cfg.kernel, layout)?;
                if layout.n_taps() + cfg.nonlinear.len() != p {
                    return Err(KilcError::numerical(
                        "tuner",
                        format!("template has {} columns, statistics {p}", layout.n_taps() + cfg.nonlinear.len()),
                    ));
                }
                if p >= k {
                    return Err(too_wide(p));
                }
                let mut data = vec![0.0; CLOSED_LEN];
                data[..4].copy_from_slice(&c);
                data[4..8].copy_from_slice(&a);
                data[8] = cfg.alpha.sqrt();
                let key = GroupKey { n_ac: layout.n_ac, n_c: layout.n_c, mode: 1, m: p, upper: true };
                return Ok((key, data));
            }
        }
        let prior = PriorFactor::from_config(&cfg)?;
        let (pw, m) = (prior.w.nrows(), prior.w.ncols());
        if pw != p {
            return Err(KilcError::numerical("tuner", format!("kernel factor has {pw} rows, statistics {p} columns")));
        }
        if m >= k {
            return Err(too_wide(m));
        }
        let mut data = vec![0.0; p * m];
        for c in 0..m {
            for l in 0..p {
                data[c * p + l] = prior.w[(l, c)] * prepared.row_scale[l] * prepared.y_scale;
            }
        }
        Ok((GroupKey { n_ac: t.layout.n_ac, n_c: t.layout.n_c, mode: 0, m, upper: prior.upper_triangular }, data))
    }

    /// The statistics buffer of a layout (uploaded on first use).
    fn stats_buffer(&self, state: &mut State, layout: (usize, usize), prep: &Prepared) -> wgpu::Buffer {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        (prep.k, prep.p, prep.n_samples, prep.y_scale.to_bits()).hash(&mut h);
        for x in prep.r.iter().chain(&prep.row_scale) {
            x.to_bits().hash(&mut h);
        }
        let key = (layout.0, layout.1, h.finish());
        if let Some(b) = state.stats.get(&key) {
            return b.clone();
        }
        if state.stats.len() >= MAX_CACHED_STATS {
            state.stats.clear();
        }
        let mut data = prep.r.clone();
        data.extend_from_slice(&prep.row_scale);
        data.push(prep.y_scale);
        let buf = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("kilc statistics"),
            contents: &self.precision.encode(&data),
            usage: wgpu::BufferUsages::STORAGE,
        });
        state.stats.insert(key, buf.clone());
        buf
    }

    /// Run all groups in one submission; returns each group's output rows.
    fn run(&self, bank: &StatsBank, groups: &BTreeMap<GroupKey, Vec<Job>>) -> Result<Vec<Vec<f64>>> {
        let mut state = self.state.lock().map_err(|_| device_error("backend state poisoned by an earlier panic"))?;
        let eb = self.precision.bytes();
        struct Chunk {
            group: usize,
            bind: wgpu::BindGroup,
            out: wgpu::Buffer,
            out_bytes: u64,
            n: usize,
            mode: u32,
            m: usize,
            w_groups: u32,
            m_groups: u32,
        }
        // Plan chunks and the scratch size.
        let mut plans = Vec::new();
        let mut scratch_bytes = 0u64;
        for (key, jobs) in groups {
            let prep =
                bank.get(crate::kernel::FirLayout { n_ac: key.n_ac, n_c: key.n_c }).ok_or_else(|| device_error("statistics vanished"))?;
            let (k, p, m) = (prep.k as u64, prep.p as u64, key.m as u64);
            let stride = (k + m) * (m + 1) + if key.mode == 1 { p * m } else { 0 };
            let per_cand = if key.mode == 1 { CLOSED_LEN as u64 } else { p * m };
            let biggest = (stride * eb).max(per_cand * eb).max((m + 1) * eb);
            if biggest > self.max_binding || stride > u32::MAX as u64 {
                return Err(device_error(format!(
                    "one candidate needs {biggest} bytes of device memory; the adapter binds at most {}",
                    self.max_binding
                )));
            }
            let m_groups = ((k + m) * (m + 1)).div_ceil(64);
            if m_groups > MAX_GROUPS as u64 {
                return Err(device_error(format!("{m} factor columns exceed the dispatch size of one candidate")));
            }
            let limit = (self.max_binding / biggest).min(MAX_GROUPS as u64) as usize;
            let chunk = limit.min(jobs.len()).max(1);
            scratch_bytes = scratch_bytes.max(chunk as u64 * stride * eb);
            plans.push((key, jobs, prep, stride, chunk));
        }
        let scratch = match &state.scratch {
            Some(b) if b.size() >= scratch_bytes => b.clone(),
            _ => {
                let b = self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("kilc scratch"),
                    size: scratch_bytes.max(16),
                    usage: wgpu::BufferUsages::STORAGE,
                    mapped_at_creation: false,
                });
                state.scratch = Some(b.clone());
                b
            }
        };
        let scope_v = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let scope_m = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let max_m = groups.keys().map(|k| k.m).max().unwrap_or(0);
        let mut steps = vec![0u8; (max_m.max(1) as u64 * self.step_align) as usize];
        for j in 0..max_m {
            let at = j * self.step_align as usize;
            steps[at..at + 4].copy_from_slice(&(j as u32).to_le_bytes());
        }
        let steps = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("kilc steps"),
            contents: &steps,
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let mut chunks = Vec::new();
        for (gi, (key, jobs, prep, stride, chunk)) in plans.iter().enumerate() {
            let stats = self.stats_buffer(&mut state, (key.n_ac, key.n_c), prep);
            for part in jobs.chunks(*chunk) {
                let params = Params {
                    k: prep.k as u32,
                    p: prep.p as u32,
                    m: key.m as u32,
                    upper: key.upper as u32,
                    mode: key.mode,
                    n_ac: key.n_ac as u32,
                    n_c: key.n_c as u32,
                    n_cand: part.len() as u32,
                    stride: *stride as u32,
                    pad: [0; 3],
                };
                let ubuf = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("kilc params"),
                    contents: bytemuck::bytes_of(&params),
                    usage: wgpu::BufferUsages::UNIFORM,
                });
                let mut packed = Vec::with_capacity(part.len() * part[0].data.len());
                for j in part {
                    packed.extend_from_slice(&j.data);
                }
                let cbuf = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("kilc candidates"),
                    contents: &self.precision.encode(&packed),
                    usage: wgpu::BufferUsages::STORAGE,
                });
                let out_bytes = part.len() as u64 * (key.m as u64 + 1) * eb;
                let out = self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("kilc output"),
                    size: out_bytes,
                    usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                });
                let bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("evidence"),
                    layout: &self.layout,
                    entries: &[
                        wgpu::BindGroupEntry { binding: 0, resource: ubuf.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 1, resource: stats.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 2, resource: cbuf.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 3, resource: scratch.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 4, resource: out.as_entire_binding() },
                        wgpu::BindGroupEntry {
                            binding: 5,
                            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                                buffer: &steps,
                                offset: 0,
                                size: wgpu::BufferSize::new(16),
                            }),
                        },
                    ],
                });
                let (p, m) = (prep.p as u64, key.m as u64);
                let w_groups = (p * m).div_ceil(64) as u32;
                let m_groups = ((prep.k as u64 + m) * (m + 1)).div_ceil(64) as u32;
                chunks.push(Chunk { group: gi, bind, out, out_bytes, n: part.len(), mode: key.mode, m: key.m, w_groups, m_groups });
            }
        }
        let total: u64 = chunks.iter().map(|c| c.out_bytes).sum();
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("kilc readback"),
            size: total.max(8),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("kilc batch") });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("evidence"), timestamp_writes: None });
            let n_steps = chunks.iter().map(|c| c.m).max().unwrap_or(0);
            let offsets: Vec<u32> = (0..n_steps.max(1)).map(|j| (j as u64 * self.step_align) as u32).collect();
            for c in &chunks {
                let n = c.n as u32;
                if c.mode == 1 {
                    pass.set_pipeline(&self.pipelines.form_w);
                    pass.set_bind_group(0, &c.bind, &offsets[..1]);
                    pass.dispatch_workgroups(c.w_groups, n, 1);
                }
                pass.set_pipeline(&self.pipelines.form_m);
                pass.set_bind_group(0, &c.bind, &offsets[..1]);
                pass.dispatch_workgroups(c.m_groups, n, 1);
                pass.set_pipeline(&self.pipelines.step);
                for off in &offsets[..c.m] {
                    pass.set_bind_group(0, &c.bind, std::slice::from_ref(off));
                    pass.dispatch_workgroups(n, 1, 1);
                }
                pass.set_pipeline(&self.pipelines.residual);
                pass.set_bind_group(0, &c.bind, &offsets[..1]);
                pass.dispatch_workgroups(n, 1, 1);
            }
        }
        let mut offset = 0;
        for c in &chunks {
            enc.copy_buffer_to_buffer(&c.out, 0, &staging, offset, c.out_bytes);
            offset += c.out_bytes;
        }
        let values = self.submit_and_read(enc, &staging, scope_v, scope_m, "gpu backend", |bytes| self.precision.decode(bytes))?;
        let mut outs: Vec<Vec<f64>> = vec![Vec::new(); groups.len()];
        let mut at = 0usize;
        for c in &chunks {
            let len = (c.out_bytes / eb) as usize;
            outs[c.group].extend_from_slice(&values[at..at + len]);
            at += len;
        }
        Ok(outs)
    }
}

/// The profiled log evidence from the pivots and residual (as [`Prepared::profiled`]).
fn finish(prep: &Prepared, row: &[f64]) -> Result<Evaluation> {
    let m = row.len() - 1;
    let n = prep.n_samples as f64;
    let gamma_s = row[m] / n;
    if !(gamma_s > 0.0 && gamma_s.is_finite()) {
        return Err(KilcError::numerical("evidence", format!("profiled noise variance {gamma_s} is not positive")));
    }
    let log_det: f64 = row[..m].iter().map(|d| 2.0 * d.abs().ln()).sum();
    let lp = -0.5 * (n + n * gamma_s.ln() + log_det + n * (2.0 * std::f64::consts::PI).ln()) - n * prep.y_scale.ln();
    if !lp.is_finite() {
        return Err(KilcError::numerical("evidence", "log evidence is not finite"));
    }
    Ok(Evaluation { log_evidence: lp, gamma: gamma_s * prep.y_scale * prep.y_scale })
}

impl EvidenceBackend for GpuBackend {
    fn name(&self) -> String {
        format!("{} ({}, {})", self.info.name, self.info.backend, self.info.device_type)
    }

    fn precision(&self) -> &'static str {
        match self.precision {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }

    fn evaluate(&self, bank: &StatsBank, templates: &[Template], batch: &[Candidate]) -> Vec<Result<Evaluation>> {
        let mut results: Vec<Option<Result<Evaluation>>> = (0..batch.len()).map(|_| None).collect();
        let mut groups: BTreeMap<GroupKey, Vec<Job>> = BTreeMap::new();
        for (index, cand) in batch.iter().enumerate() {
            match self.pack(bank, templates, cand) {
                Ok((key, data)) => groups.entry(key).or_default().push(Job { index, data }),
                Err(e) => results[index] = Some(Err(e)),
            }
        }
        if !groups.is_empty() {
            match self.run(bank, &groups) {
                Ok(outs) => {
                    for ((key, jobs), out) in groups.iter().zip(&outs) {
                        let prep = bank.get(kernel::FirLayout { n_ac: key.n_ac, n_c: key.n_c });
                        let w = key.m + 1;
                        for (i, job) in jobs.iter().enumerate() {
                            results[job.index] = Some(match (prep, out.get(i * w..(i + 1) * w)) {
                                (Some(prep), Some(row)) => finish(prep, row),
                                _ => Err(device_error("missing output row")),
                            });
                        }
                    }
                }
                Err(e) => {
                    let msg = e.to_string();
                    for jobs in groups.values() {
                        for job in jobs {
                            results[job.index] = Some(Err(device_error(msg.clone())));
                        }
                    }
                }
            }
        }
        let mut results: Vec<Result<Evaluation>> =
            results.into_iter().map(|r| r.unwrap_or_else(|| Err(device_error("candidate not evaluated")))).collect();
        if self.precision == Precision::F32 && self.verify_top > 0 {
            let mut order: Vec<(usize, f64)> =
                results.iter().enumerate().filter_map(|(i, r)| r.as_ref().ok().map(|e| (i, e.log_evidence))).collect();
            order.sort_by(|a, b| b.1.total_cmp(&a.1));
            for &(i, _) in order.iter().take(self.verify_top) {
                results[i] = cpu::evaluate_one(bank, templates, &batch[i]);
            }
        }
        results
    }
}
