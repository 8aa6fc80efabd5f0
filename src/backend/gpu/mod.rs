//! The wgpu evidence backend: batches of candidates evaluated by WGSL compute
//! shaders (`shaders/evidence.wgsl`), one workgroup per candidate.
//!
//! Per candidate the GPU forms `B = R_Phi D W` and triangularises
//! `[[B, r_y], [I_m, 0]]` exactly as [`crate::evidence::Prepared::profiled`]
//! does on the CPU; the host turns the pivots and the residual into the
//! profiled log evidence. `W` is built in the shader for TC, DC and identity
//! (closed form, 12 numbers per candidate) and for OBF (from its poles,
//! weights and counts, 55 numbers), and packed dense by the host only for SS
//! and kernel sums ([`GpuBackend::packing`] says which).
//!
//! Statistics are uploaded once per layout and cached (keyed by layout and a
//! fingerprint of the data). A batch is one submission: candidates are
//! grouped by structure, chunked to the adapter's buffer limits, and read
//! back once.
//!
//! Adapters without `SHADER_F64` run the same shader in f32 on the
//! normalised statistics, but only for structures whose statistics satisfy
//! the f32 rule of `precision` (a bound from the condition number of the
//! equilibrated factor); every other candidate is evaluated on the CPU in
//! f64, and the best f32 candidates of each batch are re-evaluated on the
//! CPU in f64 (see [`GpuOptions::verify_top`]). Each result says its
//! arithmetic ([`Evaluation::precision`]).
//!
//! The square-root statistics themselves are built on the device too
//! (`statistics`, f64 only), through [`EvidenceBackend::statistics`].
//!
//! Stage 2, landscape and region: [`EvidenceBackend::evaluate_configs`] with
//! `request.gradients = false` runs any batch on the device (fixed, bounded
//! or profiled noise); with `request.gradients = true` the device computes
//! values and gradients for closed-form factors (TC, DC, identity) in f64 with
//! profiled noise, pulled back through the prior factor as the CPU does
//! (`crate::evidence::pullback`); every other item, and those whose factor's
//! pivots are too far apart for the pull-back, is computed on the CPU in f64
//! (rayon across the items).

pub mod adapters;
mod buffers;
mod evidence;
pub mod lifted;
mod pack;
internal! { mod precision; }
internal! { mod statistics; }

pub use adapters::{adapter_filter_from_env, list_adapters, AdapterInfo, AdapterList};
use adapters::{describe, enumerate, instance, type_rank};
pub(crate) use buffers::Precision;
use buffers::State;
use evidence::Pipelines;

use super::{BuiltStatistics, Evaluation, EvidenceBackend, Request, StatsBank};
use crate::basis::Basis;
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::evidence::TrialSignals;
use crate::model::ClosedLoop;
use pack::{GroupKey, Job};
use std::collections::BTreeMap;
use std::sync::{Mutex, OnceLock};

/// WGSL source of the evidence shader (f64; the f32 variant is derived from it).
pub const EVIDENCE_WGSL: &str = include_str!("../../../shaders/evidence.wgsl");

/// Workgroups per dispatch dimension used by the host (the WebGPU minimum limit).
const MAX_GROUPS: usize = 65535;
/// Upper bound on any one buffer this backend allocates (bytes).
const MAX_BUFFER_BYTES: u64 = 256 << 20;
/// Items per slice of a batch: slices are packed while the previous one runs.
const PIPELINE_ITEMS: usize = 4096;
/// Statistics kept on the device before the cache is flushed.
const MAX_CACHED_STATS: usize = 64;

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
    /// Rows per block of the device statistics (None: `statistics::DEFAULT_BLOCK_ROWS`,
    /// fewer where the buffer limits require); a small value forces many blocks.
    pub stats_block_rows: Option<usize>,
    /// Items per slice of a batch (None: 4,096); the host packs a slice while
    /// the device runs the previous one. A small value forces many slices.
    pub slice_items: Option<usize>,
}

impl Default for GpuOptions {
    fn default() -> Self {
        GpuOptions { adapter: None, force_f32: false, verify_top: 8, max_buffer_bytes: None, stats_block_rows: None, slice_items: None }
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
    stats_block_rows: Option<usize>,
    slice_items: usize,
    state: Mutex<State>,
    /// Pipelines of `statistics.wgsl`, built on first use (f64 only), then kept.
    stats_pipelines: OnceLock<statistics::StatsPipelines>,
}

impl std::fmt::Debug for GpuBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuBackend").field("adapter", &self.info).field("precision", &self.precision).finish()
    }
}

fn device_error(reason: impl Into<String>) -> KilcError {
    KilcError::numerical("gpu backend", reason)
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
        let pipelines = Pipelines {
            form_w: make("form_w"),
            form_w_obf: make("form_w_obf"),
            form_m: make("form_m"),
            step: make("step"),
            residual: make("residual"),
            gradient: [make("g_inv"), make("g_sol"), make("g_c"), make("g_pull"), make("g_contract")],
        };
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
            stats_block_rows: opts.stats_block_rows.filter(|&r| r > 0),
            slice_items: opts.slice_items.filter(|&n| n > 0).unwrap_or(PIPELINE_ITEMS),
            state: Mutex::new(State::default()),
            stats_pipelines: OnceLock::new(),
        })
    }

    /// The adapter this backend runs on.
    pub fn adapter(&self) -> &AdapterInfo {
        &self.info
    }

    /// How a configuration's factor reaches the shader: `closed form` (TC,
    /// DC, identity: twelve numbers), `obf poles` (OBF: poles, weights and
    /// counts, 55 numbers) or `dense` (a host-packed `p x m` factor: SS, sums).
    pub fn packing(&self, bank: &StatsBank, cfg: &KilcConfig) -> Result<&'static str> {
        Ok(match self.pack(bank, cfg)?.0.mode {
            1 => "closed form",
            3 => "obf poles",
            _ => "dense",
        })
    }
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

    /// On the device where it can ([`GpuBackend::device_statistics`]); on the
    /// CPU, saying why in [`BuiltStatistics::device`], where it cannot (f32
    /// adapter, measured closed loop, too many states).
    fn statistics(&self, cl: &ClosedLoop, ts: f64, basis: &Basis, trials: &[TrialSignals]) -> Result<BuiltStatistics> {
        Ok(match self.device_statistics(cl, ts, basis, trials)? {
            statistics::Outcome::Built(statistics) => BuiltStatistics { statistics, device: self.name() },
            statistics::Outcome::Unsupported(why) => BuiltStatistics {
                statistics: crate::evidence::Statistics::from_trials(cl, ts, basis, trials)?,
                device: format!("cpu ({why})"),
            },
        })
    }

    fn lockstep(&self) -> bool {
        true
    }

    fn evaluate_configs(&self, bank: &StatsBank, items: &[KilcConfig], request: Request) -> Vec<Result<Evaluation>> {
        let mut results: Vec<Option<Result<Evaluation>>> = (0..items.len()).map(|_| None).collect();
        let Some(noise) = request.objective.noise() else {
            // GCV, SURE and trial CV have no shader: every item on the CPU, in f64.
            let all: Vec<usize> = (0..items.len()).collect();
            on_the_cpu(bank, items, &all, request, &mut results);
            return results.into_iter().map(|r| r.unwrap_or_else(|| Err(device_error("candidate not evaluated")))).collect();
        };
        if request.gradients {
            // The device computes the gradient for closed-form factors (TC, DC,
            // identity) in f64 with profiled noise; every other item's
            // gradient is the CPU's.
            let device = self.precision == Precision::F64 && noise == crate::evidence::bank::Noise::Profiled;
            let on_device: Vec<usize> = (0..items.len())
                .filter(|&i| device && items[i].kernel.family_impl().closed_form_jacobian(&items[i].kernel).is_some())
                .collect();
            let rest: Vec<usize> = (0..items.len()).filter(|i| !on_device.contains(i)).collect();
            on_the_cpu(bank, items, &rest, request, &mut results);
            self.run_on_device(bank, items, &on_device, request, true, &mut results);
            return results.into_iter().map(|r| r.unwrap_or_else(|| Err(device_error("candidate not evaluated")))).collect();
        }
        // The f32 rule: structures whose statistics f32 cannot hold go to the CPU in f64.
        let mut on_cpu = Vec::new();
        if self.precision == Precision::F32 {
            let mut cache = match self.state.lock() {
                Ok(s) => s,
                Err(_) => {
                    return items.iter().map(|_| Err(device_error("backend state poisoned by an earlier panic"))).collect();
                }
            };
            for (index, cfg) in items.iter().enumerate() {
                let Ok(prep) = bank.for_config(cfg) else { continue };
                let layout = cfg.fir().unwrap_or(crate::kernel::FirLayout { n_ac: 0, n_c: 0 });
                let key = (layout.n_ac, layout.n_c, buffers::fingerprint(prep));
                if !*cache.f32_ok.entry(key).or_insert_with(|| precision::f32_holds(prep)) {
                    on_cpu.push(index);
                }
            }
        }
        on_the_cpu(bank, items, &on_cpu, request, &mut results);
        let todo: Vec<usize> = (0..items.len()).filter(|&i| results[i].is_none()).collect();
        self.run_on_device(bank, items, &todo, request, false, &mut results);
        let mut results: Vec<Result<Evaluation>> =
            results.into_iter().map(|r| r.unwrap_or_else(|| Err(device_error("candidate not evaluated")))).collect();
        precision::verify_f32(self, bank, items, request, &mut results);
        results
    }
}

impl GpuBackend {
    /// Evaluate `items[todo]` on the device (with the gradient where `grad`;
    /// those items must have closed-form factors, and a group that is not
    /// square upper triangular goes to the CPU), into `results`.
    fn run_on_device(
        &self,
        bank: &StatsBank,
        items: &[KilcConfig],
        todo: &[usize],
        request: Request,
        grad: bool,
        results: &mut [Option<Result<Evaluation>>],
    ) {
        // Slices of the batch go to the device one after another without
        // waiting: the host packs slice i + 1 while the device runs slice i, and
        // the read-backs are collected at the end.
        let mut pending = Vec::new();
        let mut on_cpu = Vec::new();
        for slice in todo.chunks(self.slice_items) {
            let mut groups: BTreeMap<GroupKey, Vec<Job>> = BTreeMap::new();
            for &index in slice {
                match self.pack(bank, &items[index]) {
                    // The device pulls the gradient back through W as the CPU does
                    // (square upper-triangular closed forms whose pivots allow it);
                    // every other gradient is the CPU's, so both compute the same form.
                    Ok((key, ref data)) if grad && !(key.mode == 1 && key.upper && pack::pivots_allow_pull_back(&key, data)) => {
                        on_cpu.push(index)
                    }
                    Ok((mut key, data)) => {
                        key.grad = grad;
                        groups.entry(key).or_default().push(Job { index, data })
                    }
                    Err(e) => results[index] = Some(Err(e)),
                }
            }
            if groups.is_empty() {
                continue;
            }
            let submitted = self.submit(bank, &groups);
            pending.push((groups, submitted));
        }
        on_the_cpu(bank, items, &on_cpu, request, results);
        // Items whose device gradient is not finite (where the CPU's pull-back
        // falls back to its direct form).
        let mut retry = Vec::new();
        for (groups, submitted) in pending {
            match submitted.and_then(|p| p.wait(self)) {
                Ok(outs) => {
                    for ((key, jobs), out) in groups.iter().zip(&outs) {
                        let prep = bank.get(crate::kernel::FirLayout { n_ac: key.n_ac, n_c: key.n_c });
                        let w = evidence::out_stride(key);
                        for (i, job) in jobs.iter().enumerate() {
                            results[job.index] = Some(match (prep, out.get(i * w..(i + 1) * w)) {
                                (Some(prep), Some(row)) if key.grad => {
                                    match evidence::finish_gradient(prep, &items[job.index], row, key.m, self.precision()) {
                                        Ok(Some(e)) => Ok(e),
                                        Ok(None) => {
                                            retry.push(job.index);
                                            continue;
                                        }
                                        Err(e) => Err(e),
                                    }
                                }
                                (Some(prep), Some(row)) => {
                                    evidence::finish(prep, row, request.objective.noise().unwrap_or_default(), self.precision())
                                }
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
        on_the_cpu(bank, items, &retry, request, results);
    }
}

/// Evaluate `items[indices]` on the CPU backend (in f64) into `results`.
fn on_the_cpu(bank: &StatsBank, items: &[KilcConfig], indices: &[usize], request: Request, results: &mut [Option<Result<Evaluation>>]) {
    if indices.is_empty() {
        return;
    }
    let cfgs: Vec<KilcConfig> = indices.iter().map(|&i| items[i].clone()).collect();
    for (&i, r) in indices.iter().zip(super::cpu::CpuBackend.evaluate_configs(bank, &cfgs, request)) {
        results[i] = Some(r);
    }
}
