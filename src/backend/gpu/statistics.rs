//! Square-root statistics of `[Phi Y]` on the device (`shaders/statistics.wgsl`).
//!
//! The same computation as [`Statistics::from_trials`] on the CPU: the
//! signals are streamed in row blocks; each block of `[Phi Y]` (the lifted
//! products `J Psi(r)` for the largest structure, all columns at once) is
//! built on the device and folded into the running triangular factor by
//! Householder steps that skip the structural zeros of `[R; block]`. All
//! trials fold into one factor with the provisional column scales of the
//! first trial, and the factor is rescaled at the end to the exact rms
//! scales, as on the CPU. Only the `(p + 1) x (p + 1)` factor and the sums of
//! squares come back.
//!
//! What the host does per block: the window of `r` the anti-causal columns
//! read, the shifts of `J r` (the causal FIR columns, computed once per trial
//! by the CPU filter, O(N) per trial), the filtered nonlinear columns and `Y`,
//! divided by the provisional scales and written into one upload buffer. The
//! anti-causal columns (each its own closed-loop recursion, O(N n^2) per
//! column) are filtered on the device, one invocation per column, with the
//! filter state carried from block to block. Blocks are submitted without
//! waiting: the host packs block `i + 1` while the device folds block `i`,
//! and waits only to keep at most [`IN_FLIGHT`] blocks queued.
//!
//! Block size: [`DEFAULT_BLOCK_ROWS`] rows, fewer where the adapter's buffer
//! limits (or [`super::GpuOptions::max_buffer_bytes`]) require, or
//! [`super::GpuOptions::stats_block_rows`].
//!
//! Needs `SHADER_F64`; a measured closed loop (an impulse response instead of
//! a realisation), realisations with more than [`MAX_STATE`] states and
//! records with fewer samples in all than columns are [`Unsupported`] (the
//! caller builds those on the CPU).
use super::lifted::MAX_STATE;
use super::{device_error, GpuBackend, Precision, MAX_GROUPS};
use crate::basis::Basis;
use crate::error::{KilcError, Result};
use crate::evidence::stats::{mix_scale, rms, scale_or_one};
use crate::evidence::{Statistics, TrialSignals};
use crate::model::ClosedLoop;
use faer::Mat;
use std::collections::VecDeque;
use wgpu::util::DeviceExt;

/// WGSL source of the statistics shader.
pub const STATISTICS_WGSL: &str = include_str!("../../../shaders/statistics.wgsl");

/// Rows of `[Phi Y]` per block when the limits allow it.
pub const DEFAULT_BLOCK_ROWS: usize = 16384;

/// Blocks submitted ahead of the device before the host waits.
const IN_FLIGHT: usize = 4;

/// Rows one `fill_anticausal` dispatch filters (`FILTER_ROWS` in `statistics.wgsl`).
const FILTER_ROWS: usize = 256;

/// Invocations per workgroup of the per-entry entry points.
const WG_SMALL: u32 = 64;

/// Why the device cannot build these statistics (the caller falls back to the CPU).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Unsupported {
    /// The backend runs in f32 (no `SHADER_F64`, or forced).
    #[error("adapter {0} runs in f32; device statistics need SHADER_F64 (the regressor's condition number is far beyond f32)")]
    NoF64(String),
    /// The closed loop is a measured impulse response.
    #[error("the closed loop is a measured impulse response (no state-space realisation to filter with on the device)")]
    Measured,
    /// The realisation of `J` has too many states for the shader.
    #[error("the realisation of J has {0} states; the shader holds at most {MAX_STATE}")]
    TooManyStates(usize),
    /// Fewer samples in all than columns: the factor has fewer rows than
    /// columns, which the device's square factor does not represent (and
    /// such data is small enough for the CPU).
    #[error("{samples} samples in all for {columns} columns of [Phi Y]: fewer samples than columns")]
    ShortRecord {
        /// Total samples.
        samples: usize,
        /// Columns of `[Phi Y]`.
        columns: usize,
    },
}

/// Device statistics: the statistics, or why the device cannot build them.
#[derive(Debug)]
pub enum Outcome {
    /// Built on the device.
    Built(Statistics),
    /// Not possible on this device (see the reason); nothing was computed.
    Unsupported(Unsupported),
}

/// Uniform block of the shader (must match `Params` in `statistics.wgsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    p1: u32,
    n_ac: u32,
    n_c: u32,
    n_fir: u32,
    b: u32,
    ld: u32,
    n_state: u32,
    trial: u32,
}

/// The entry points of `statistics.wgsl` and their bind group layout (built once per backend).
pub(super) struct StatsPipelines {
    layout: wgpu::BindGroupLayout,
    fill_anticausal: wgpu::ComputePipeline,
    fill_rest: wgpu::ComputePipeline,
    col_ss: wgpu::ComputePipeline,
    qr_step: wgpu::ComputePipeline,
    qr_finish: wgpu::ComputePipeline,
}

impl StatsPipelines {
    /// Compile the shader and build its pipelines (f64 adapters only).
    pub(super) fn new(device: &wgpu::Device, adapter: &str) -> Result<Self> {
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("statistics.wgsl"),
            source: wgpu::ShaderSource::Wgsl(STATISTICS_WGSL.into()),
        });
        let entry = |binding: u32, ty: wgpu::BufferBindingType, dynamic: bool| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty,
                has_dynamic_offset: dynamic,
                min_binding_size: if dynamic { wgpu::BufferSize::new(16) } else { None },
            },
            count: None,
        };
        let ro = wgpu::BufferBindingType::Storage { read_only: true };
        let rw = wgpu::BufferBindingType::Storage { read_only: false };
        let uniform = wgpu::BufferBindingType::Uniform;
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("statistics"),
            entries: &[
                entry(0, uniform, false),
                entry(1, ro, false),
                entry(2, ro, false),
                entry(3, rw, false),
                entry(4, rw, false),
                entry(5, rw, false),
                entry(6, uniform, true),
            ],
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("statistics"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let make = |name: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: Some(&pl),
                module: &module,
                entry_point: Some(name),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let pipelines = StatsPipelines {
            fill_anticausal: make("fill_anticausal"),
            fill_rest: make("fill_rest"),
            col_ss: make("col_ss"),
            qr_step: make("qr_step"),
            qr_finish: make("qr_finish"),
            layout,
        };
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(device_error(format!("statistics shader rejected on {adapter}: {e}")));
        }
        Ok(pipelines)
    }
}

/// One trial's host-side signals: `r`, `J r`, the filtered nonlinear columns, `Y`.
struct HostTrial<'a> {
    r: &'a [f64],
    y: &'a [f64],
    g0: Vec<f64>,
    nl: Vec<Vec<f64>>,
}

impl GpuBackend {
    /// Rows per block for `p1` columns and the given upload columns, within the limits.
    fn stats_block_rows(&self, p1: usize, n_ac: usize, n_c: usize, n_nl: usize) -> Result<usize> {
        let cap = (self.max_binding / 8) as usize;
        let by_work = (cap / p1).saturating_sub(p1);
        let by_sig = cap.saturating_sub(n_ac + n_c) / (3 + n_nl);
        let by_grid = MAX_GROUPS * WG_SMALL as usize;
        let want = self.stats_block_rows.unwrap_or(DEFAULT_BLOCK_ROWS);
        let rows = want.min(by_work).min(by_sig).min(by_grid);
        if rows == 0 {
            return Err(device_error(format!(
                "statistics of {p1} columns need {} bytes for the factor alone; the adapter binds at most {}",
                (p1 as u64 + 1) * p1 as u64 * 8,
                self.max_binding
            )));
        }
        Ok(rows)
    }

    /// Square-root statistics of `trials` under `basis` on the device (see the module documentation).
    pub fn device_statistics(&self, cl: &ClosedLoop, ts: f64, basis: &Basis, trials: &[TrialSignals]) -> Result<Outcome> {
        if trials.is_empty() {
            return Err(KilcError::input("data", "no trials given"));
        }
        if self.precision != Precision::F64 {
            return Ok(Outcome::Unsupported(Unsupported::NoF64(self.info.name.clone())));
        }
        let Some(sp) = cl.try_sp_state_space() else {
            return Ok(Outcome::Unsupported(Unsupported::Measured));
        };
        if sp.n > MAX_STATE {
            return Ok(Outcome::Unsupported(Unsupported::TooManyStates(sp.n)));
        }
        let pipes = match self.stats_pipelines.get() {
            Some(p) => p,
            None => {
                let built = StatsPipelines::new(&self.device, &self.info.name)?;
                self.stats_pipelines.get_or_init(|| built)
            }
        };
        let p = basis.n_theta();
        let p1 = p + 1;
        let (n_ac, n_c) = basis.fir.map_or((0, 0), |l| (l.n_ac, l.n_c));
        let n_fir = basis.n_fir();
        let n_nl = basis.nonlinear.len();
        // Host side of every trial first: the same checks as the CPU, and the
        // provisional scales of the first trial.
        let mut host = Vec::with_capacity(trials.len());
        for tr in trials {
            basis.check_length(tr.r.len(), "n_ac + n_c")?;
            let n = tr.y.len();
            if p > 0 && tr.r.len() != n {
                return Err(KilcError::input("data", format!("column 0 has {} samples, Y has {n}", tr.r.len())));
            }
            let g0 = if basis.fir.is_some() { sp.filter(&tr.r) } else { Vec::new() };
            let nl: Vec<Vec<f64>> = basis.nonlinear.iter().map(|c| sp.filter(&c.column(&tr.r, ts))).collect();
            let finite = tr.r.iter().chain(&tr.y).chain(&g0).chain(nl.iter().flatten()).all(|v| v.is_finite());
            if !finite {
                return Err(KilcError::numerical("statistics", "regressor or Y contains NaN or inf"));
            }
            host.push(HostTrial { r: &tr.r, y: &tr.y, g0, nl });
        }
        let first = &host[0];
        let fir_scale = scale_or_one(rms(&first.g0));
        let prov: Vec<f64> = (0..p1)
            .map(|j| {
                if j < n_fir {
                    fir_scale
                } else if j < p {
                    scale_or_one(rms(&first.nl[j - n_fir]))
                } else {
                    scale_or_one(rms(first.y))
                }
            })
            .collect();
        let total: usize = trials.iter().map(|t| t.y.len()).sum();
        if total < p1 {
            return Ok(Outcome::Unsupported(Unsupported::ShortRecord { samples: total, columns: p1 }));
        }
        let bmax = self.stats_block_rows(p1, n_ac, n_c, n_nl)?;
        let ld = p1 + bmax;
        let device = &self.device;
        let scope_v = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let scope_m = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let mut model = Vec::with_capacity(sp.n * sp.n + 2 * sp.n + 2);
        model.extend_from_slice(&sp.a);
        model.extend_from_slice(&sp.b);
        model.extend_from_slice(&sp.c);
        model.push(sp.d);
        model.push(1.0 / fir_scale);
        let storage = |label: &str, bytes: u64, extra: wgpu::BufferUsages| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: bytes.max(16),
                usage: wgpu::BufferUsages::STORAGE | extra,
                mapped_at_creation: false,
            })
        };
        let mbuf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("kilc stats model"),
            contents: bytemuck::cast_slice(&model),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let sig_len = (bmax + n_ac) + (bmax + n_c) + n_nl * bmax + bmax;
        let sbuf = storage("kilc stats signals", sig_len as u64 * 8, wgpu::BufferUsages::COPY_DST);
        let work_bytes = ld as u64 * p1 as u64 * 8;
        let wbuf = storage("kilc stats factor", work_bytes, wgpu::BufferUsages::COPY_SRC);
        let fstate_len = n_ac * 2 * sp.n;
        let fbuf = storage("kilc stats filter state", fstate_len as u64 * 8, wgpu::BufferUsages::COPY_DST);
        let aux_len = p1 + trials.len() * p1;
        let abuf = storage("kilc stats aux", aux_len as u64 * 8, wgpu::BufferUsages::COPY_SRC);
        let ubuf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("kilc stats params"),
            size: std::mem::size_of::<Params>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let n_steps = p1.max(bmax.div_ceil(FILTER_ROWS));
        let mut steps = vec![0u8; (n_steps as u64 * self.step_align) as usize];
        for j in 0..n_steps {
            let at = j * self.step_align as usize;
            steps[at..at + 4].copy_from_slice(&(j as u32).to_le_bytes());
        }
        let step_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("kilc stats steps"),
            contents: &steps,
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("statistics"),
            layout: &pipes.layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: ubuf.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: mbuf.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: sbuf.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 3, resource: wbuf.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 4, resource: fbuf.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 5, resource: abuf.as_entire_binding() },
                wgpu::BindGroupEntry {
                    binding: 6,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &step_buf,
                        offset: 0,
                        size: wgpu::BufferSize::new(16),
                    }),
                },
            ],
        });
        let offsets: Vec<u32> = (0..n_steps).map(|j| (j as u64 * self.step_align) as u32).collect();
        let zeros = vec![0u8; (fstate_len * 8).max(8)];
        let inv = |j: usize| 1.0 / prov[j];
        let mut queued: VecDeque<wgpu::SubmissionIndex> = VecDeque::new();
        let mut packed = vec![0.0f64; sig_len];
        for (ti, tr) in host.iter().enumerate() {
            let n = tr.y.len();
            if fstate_len > 0 {
                self.queue.write_buffer(&fbuf, 0, &zeros[..fstate_len * 8]);
            }
            let mut t0 = 0;
            while t0 < n {
                let b = bmax.min(n - t0);
                // Pack this block's inputs (laid out for b rows, as the shader reads them).
                let mut at = 0;
                for i in 0..b + n_ac {
                    packed[at + i] = tr.r.get(t0 + i).copied().unwrap_or(0.0);
                }
                at += b + n_ac;
                if n_fir > 0 {
                    for i in 0..b + n_c {
                        let t = (t0 + i) as i64 - n_c as i64;
                        packed[at + i] = if t >= 0 { tr.g0[t as usize] * inv(n_ac) } else { 0.0 };
                    }
                }
                at += b + n_c;
                for (q, col) in tr.nl.iter().enumerate() {
                    let s = inv(n_fir + q);
                    for i in 0..b {
                        packed[at + i] = col[t0 + i] * s;
                    }
                    at += b;
                }
                let s = inv(p);
                for i in 0..b {
                    packed[at + i] = tr.y[t0 + i] * s;
                }
                at += b;
                let params = Params {
                    p1: p1 as u32,
                    n_ac: n_ac as u32,
                    n_c: n_c as u32,
                    n_fir: n_fir as u32,
                    b: b as u32,
                    ld: ld as u32,
                    n_state: sp.n as u32,
                    trial: ti as u32,
                };
                self.queue.write_buffer(&ubuf, 0, bytemuck::bytes_of(&params));
                self.queue.write_buffer(&sbuf, 0, bytemuck::cast_slice(&packed[..at]));
                let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("kilc stats block") });
                if n_ac > 0 {
                    let mut pass =
                        enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("stats filter"), timestamp_writes: None });
                    pass.set_pipeline(&pipes.fill_anticausal);
                    for off in &offsets[..b.div_ceil(FILTER_ROWS)] {
                        pass.set_bind_group(0, &bind, std::slice::from_ref(off));
                        pass.dispatch_workgroups((n_ac as u32).div_ceil(WG_SMALL), 1, 1);
                    }
                }
                {
                    let mut pass =
                        enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("statistics"), timestamp_writes: None });
                    pass.set_pipeline(&pipes.fill_rest);
                    pass.set_bind_group(0, &bind, &offsets[..1]);
                    pass.dispatch_workgroups((b as u32).div_ceil(WG_SMALL), (p1 - n_ac) as u32, 1);
                    pass.set_pipeline(&pipes.col_ss);
                    pass.set_bind_group(0, &bind, &offsets[..1]);
                    pass.dispatch_workgroups(p1 as u32, 1, 1);
                    pass.set_pipeline(&pipes.qr_step);
                    for (j, off) in offsets[..p1].iter().enumerate() {
                        pass.set_bind_group(0, &bind, std::slice::from_ref(off));
                        pass.dispatch_workgroups((p1 - j) as u32, 1, 1);
                    }
                    pass.set_pipeline(&pipes.qr_finish);
                    pass.set_bind_group(0, &bind, &offsets[..1]);
                    pass.dispatch_workgroups((p1 as u32).div_ceil(WG_SMALL), 1, 1);
                }
                queued.push_back(self.queue.submit([enc.finish()]));
                // Keep a few blocks queued: the host packs ahead while the device works.
                if queued.len() > IN_FLIGHT {
                    if let Some(idx) = queued.pop_front() {
                        device
                            .poll(wgpu::PollType::Wait { submission_index: Some(idx), timeout: None })
                            .map_err(|e| device_error(format!("waiting for {}: {e}", self.info.name)))?;
                    }
                }
                t0 += b;
            }
        }
        // Read back the top p1 rows of every column and the sums of squares.
        let top = p1 as u64 * 8;
        let staging = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("kilc stats readback"),
            size: top * p1 as u64 + aux_len as u64 * 8,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("kilc stats readback") });
        for j in 0..p1 as u64 {
            enc.copy_buffer_to_buffer(&wbuf, j * ld as u64 * 8, &staging, j * top, top);
        }
        enc.copy_buffer_to_buffer(&abuf, 0, &staging, top * p1 as u64, aux_len as u64 * 8);
        let values = self.submit_and_read(enc, &staging, scope_v, scope_m, "gpu statistics", bytemuck::pod_collect_to_vec::<u8, f64>)?;
        let (rtop, aux) = values.split_at(p1 * p1);
        // Exact rms scales per trial, mixed as the CPU mixes them.
        let mut acc: Option<(Vec<f64>, usize)> = None;
        for (ti, tr) in host.iter().enumerate() {
            let n = tr.y.len();
            let nn = n.max(1) as f64;
            let ss = &aux[p1 + ti * p1..p1 + (ti + 1) * p1];
            let scales: Vec<f64> = (0..p1).map(|j| scale_or_one((ss[j] * prov[j] * prov[j] / nn).sqrt())).collect();
            acc = Some(match acc.take() {
                None => (scales, n),
                Some((a, na)) => (a.iter().zip(&scales).map(|(&x, &y)| mix_scale(na, x, n, y)).collect(), na + n),
            });
        }
        let (mut col_scale, n_samples) = acc.ok_or_else(|| KilcError::input("data", "no trials given"))?;
        let k = p1;
        let f: Vec<f64> = prov.iter().zip(&col_scale).map(|(a, b)| a / b).collect();
        let r = Mat::from_fn(k, p1, |i, j| if j >= i { rtop[j * p1 + i] * f[j] } else { 0.0 });
        if (0..p1).any(|j| (0..k.min(j + 1)).any(|i| !r[(i, j)].is_finite())) {
            return Err(KilcError::numerical("statistics", format!("the factor from {} is not finite", self.info.name)));
        }
        let y_scale = col_scale.pop().unwrap_or(1.0);
        Ok(Outcome::Built(Statistics { basis: basis.clone(), n_samples, r, col_scale, y_scale }))
    }
}
