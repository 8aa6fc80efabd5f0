//! The evidence pipeline: entry points of `evidence.wgsl`, planning and
//! dispatch of a batch, and the profiled log evidence from the pivots.
use super::buffers::InFlight;
use super::pack::{mode_len, GroupKey, Job};
use super::{device_error, GpuBackend, MAX_GROUPS};
use crate::error::Result;
use crate::evidence::bank::Noise;
use crate::evidence::{Evaluation, Prepared, StatsBank};
use std::collections::BTreeMap;
use wgpu::util::DeviceExt;

/// Uniform block of the shader (must match `Params` in `evidence.wgsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct Params {
    k: u32,
    p: u32,
    m: u32,
    upper: u32,
    mode: u32,
    n_ac: u32,
    n_c: u32,
    n_cand: u32,
    stride: u32,
    out_stride: u32,
    n_samples: u32,
    pad: u32,
}

/// The entry points of `evidence.wgsl`.
pub(super) struct Pipelines {
    pub(super) form_w: wgpu::ComputePipeline,
    pub(super) form_w_obf: wgpu::ComputePipeline,
    pub(super) form_m: wgpu::ComputePipeline,
    pub(super) step: wgpu::ComputePipeline,
    pub(super) residual: wgpu::ComputePipeline,
    /// The gradient's passes (closed-form groups with `GroupKey::grad`), in order.
    pub(super) gradient: [wgpu::ComputePipeline; 6],
}

/// Contractions per output row after the pivots and the residual (gradient groups).
pub(super) const CONTRACTIONS: usize = 9;

/// Scratch numbers of the gradient's region per candidate (`grad_at` in the shader).
fn gradient_scratch(k: u64, p: u64, m: u64) -> u64 {
    m * m + k * m + m * m + m * m + p * m + m + k
}

/// Numbers per output row of a group.
pub(super) fn out_stride(key: &GroupKey) -> usize {
    key.m + 1 + if key.grad { CONTRACTIONS } else { 0 }
}

impl GpuBackend {
    /// Run all groups in one submission and wait; returns each group's output rows.
    #[allow(dead_code)] // the synchronous form of `submit` + `Pending::wait`
    pub(super) fn run(&self, bank: &StatsBank, groups: &BTreeMap<GroupKey, Vec<Job>>) -> Result<Vec<Vec<f64>>> {
        self.submit(bank, groups)?.wait(self)
    }

    /// Record and submit all groups in one submission without waiting for the device.
    pub(super) fn submit(&self, bank: &StatsBank, groups: &BTreeMap<GroupKey, Vec<Job>>) -> Result<Pending> {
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
            /// Grids of the gradient passes, for gradient groups.
            grad: Option<[u32; 4]>,
        }
        // Plan chunks and the scratch size.
        let mut plans = Vec::new();
        let mut scratch_bytes = 0u64;
        for (key, jobs) in groups {
            let prep =
                bank.get(crate::kernel::FirLayout { n_ac: key.n_ac, n_c: key.n_c }).ok_or_else(|| device_error("statistics vanished"))?;
            let (k, p, m) = (prep.k as u64, prep.p as u64, key.m as u64);
            let stride = (k + m) * (m + 1)
                + match key.mode {
                    1 => p * m,
                    3 => p * m + 2 * p,
                    _ => 0,
                }
                + if key.grad { gradient_scratch(k, p, m) } else { 0 };
            let per_cand = mode_len(key.mode).map_or(p * m, |l| l as u64);
            let biggest = (stride * eb).max(per_cand * eb).max((m + 1) * eb);
            if biggest > self.max_binding || stride > u32::MAX as u64 {
                return Err(device_error(format!(
                    "one candidate needs {biggest} bytes of device memory; the adapter binds at most {}",
                    self.max_binding
                )));
            }
            let m_groups = ((k + m) * (m + 1)).max(k * m + m).div_ceil(64);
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
                    out_stride: out_stride(key) as u32,
                    n_samples: prep.n_samples as u32,
                    pad: 0,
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
                let out_bytes = part.len() as u64 * out_stride(key) as u64 * eb;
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
                // Grids of the gradient's entry-wise passes (g_b, g_x, g_gb, g_gw).
                let k = prep.k as u64;
                let g_groups = [(k * m + m), (m * m + k), m * m, p * m].map(|e| e.div_ceil(64) as u32);
                chunks.push(Chunk {
                    group: gi,
                    bind,
                    out,
                    out_bytes,
                    n: part.len(),
                    mode: key.mode,
                    m: key.m,
                    w_groups,
                    m_groups,
                    grad: key.grad.then_some(g_groups),
                });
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
                if c.mode == 3 {
                    pass.set_pipeline(&self.pipelines.form_w_obf);
                    pass.set_bind_group(0, &c.bind, &offsets[..1]);
                    pass.dispatch_workgroups((2 * n).div_ceil(64), 1, 1);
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
                if let Some(grids) = c.grad {
                    // g_inv, g_b, g_x, g_gb, g_gw, g_contract: one dispatch each.
                    let [inv, b, x, gb, gw, contract] = &self.pipelines.gradient;
                    for (pipe, grid) in [
                        (inv, None),
                        (b, Some(grids[0])),
                        (x, Some(grids[1])),
                        (gb, Some(grids[2])),
                        (gw, Some(grids[3])),
                        (contract, None),
                    ] {
                        pass.set_pipeline(pipe);
                        pass.set_bind_group(0, &c.bind, &offsets[..1]);
                        match grid {
                            Some(g) => pass.dispatch_workgroups(g, n, 1),
                            None => pass.dispatch_workgroups(n, 1, 1),
                        }
                    }
                }
            }
        }
        let mut offset = 0;
        for c in &chunks {
            enc.copy_buffer_to_buffer(&c.out, 0, &staging, offset, c.out_bytes);
            offset += c.out_bytes;
        }
        drop(state);
        let flight = self.submit_for_read(enc, staging, scope_v, scope_m, "gpu backend")?;
        let parts = chunks.iter().map(|c| (c.group, (c.out_bytes / eb) as usize)).collect();
        Ok(Pending { flight, parts, n_groups: groups.len() })
    }
}

/// A submitted batch: the device runs it while the host packs the next.
pub(super) struct Pending {
    flight: InFlight,
    /// (group, values) of each chunk, in read-back order.
    parts: Vec<(usize, usize)>,
    n_groups: usize,
}

impl Pending {
    /// Wait for the device and split the read-back into each group's output rows.
    pub(super) fn wait(self, gpu: &GpuBackend) -> Result<Vec<Vec<f64>>> {
        let values = gpu.finish_read(self.flight, |bytes| gpu.precision.decode(bytes))?;
        let mut outs: Vec<Vec<f64>> = vec![Vec::new(); self.n_groups];
        let mut at = 0usize;
        for (group, len) in self.parts {
            let part = values.get(at..at + len).ok_or_else(|| device_error("short read-back"))?;
            outs[group].extend_from_slice(part);
            at += len;
        }
        Ok(outs)
    }
}

/// The log evidence and its gradient from a gradient group's output row: the
/// values as [`finish`], the gradient from the nine contractions by the
/// family's [`crate::kernel::KernelFamily::closed_form_jacobian`] (profiled
/// noise only; `m` factor columns).
pub(super) fn finish_gradient(
    prep: &Prepared,
    cfg: &crate::config::KilcConfig,
    row: &[f64],
    m: usize,
    precision: &'static str,
) -> Result<Evaluation> {
    let mut e = finish(prep, &row[..m + 1], Noise::Profiled, precision)?;
    let c = row.get(m + 1..m + 1 + CONTRACTIONS).ok_or_else(|| device_error("short gradient row"))?;
    let jac = cfg.kernel.family_impl().closed_form_jacobian(&cfg.kernel).ok_or_else(|| device_error("no closed-form Jacobian"))?;
    let mut g: Vec<f64> = jac.iter().map(|d| d.causal.iter().chain(&d.anticausal).zip(&c[..8]).map(|(a, b)| a * b).sum::<f64>()).collect();
    if !cfg.nonlinear.is_empty() {
        g.push(c[8] * cfg.alpha.sqrt() / 2.0);
    }
    if g.iter().any(|v| !v.is_finite()) {
        return Err(crate::error::KilcError::numerical("gradient", "non-finite gradient from the device"));
    }
    e.gradient = Some(g);
    Ok(e)
}

/// The log evidence from the pivots and residual (as [`Prepared::profiled`],
/// with the noise model of the request).
pub(super) fn finish(prep: &Prepared, row: &[f64], noise: Noise, precision: &'static str) -> Result<Evaluation> {
    let m = row.len() - 1;
    let log_det: f64 = row[..m].iter().map(|d| 2.0 * d.abs().ln()).sum();
    let (log_evidence, gamma) = noise.log_evidence(row[m], log_det, prep.n_samples, prep.y_scale)?;
    Ok(Evaluation { score: log_evidence, gamma, gradient: None, precision })
}
