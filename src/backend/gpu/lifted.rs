//! Lifted products on the GPU: many columns (FIR and nonlinear columns of
//! `Psi`, for a batch of references, trials or models) filtered through one
//! state-space realisation, typically `J` ([`crate::model::ClosedLoop::sp_state_space`]).
//!
//! One shader invocation per column (`shaders/lifted.wgsl`) runs the
//! recursion from zero state over all samples in f64; the columns go up in
//! one buffer, one dispatch filters them all, and the outputs come back in
//! one read-back. Needs an adapter with `SHADER_F64`.
//!
//! The tuner's statistics do not come through here: `super::statistics`
//! builds the lifted products block by block on the device and folds them
//! into the square-root factor without reading them back. This function is
//! for callers that need the filtered columns themselves. It compiles its
//! pipeline per call: a pipeline kept across calls gave wrong columns on
//! lavapipe for a 32-state model after calls with 0 and 1 states (the same
//! driver's fault with long-running invocations is noted in
//! `shaders/statistics.wgsl`), and per call it is right on every case tested.

use super::{GpuBackend, Precision};
use crate::error::{KilcError, Result};
use crate::model::StateSpace;
use wgpu::util::DeviceExt;

/// WGSL source of the lifted-products shader.
pub const LIFTED_WGSL: &str = include_str!("../../../shaders/lifted.wgsl");

/// Largest state dimension the shader supports (`MAX_STATE` in `lifted.wgsl`).
pub const MAX_STATE: usize = 32;

/// Invocations per workgroup (`@workgroup_size` in `lifted.wgsl`).
const WORKGROUP: usize = 64;

/// Uniform block of the shader (must match `Params` in `lifted.wgsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n_state: u32,
    n_samples: u32,
    n_cols: u32,
    pad: u32,
}

fn lifted_error(reason: impl Into<String>) -> KilcError {
    KilcError::numerical("gpu lifted products", reason)
}

/// `ss` applied to every column from zero state (as [`StateSpace::filter`]), on the GPU.
///
/// All columns must have the same length. Errors when the backend does not
/// run in f64 (adapter without `SHADER_F64`, or `force_f32`), when the state
/// dimension exceeds [`MAX_STATE`], or when the columns exceed the adapter's
/// buffer limits.
pub fn filter_columns(gpu: &GpuBackend, ss: &StateSpace, columns: &[Vec<f64>]) -> Result<Vec<Vec<f64>>> {
    if gpu.precision != Precision::F64 {
        return Err(lifted_error(format!(
            "adapter {} runs in f32; lifted products need SHADER_F64 (an adapter with 64-bit shader floats, not forced to f32)",
            gpu.info.name
        )));
    }
    let n = ss.n;
    if n > MAX_STATE {
        return Err(lifted_error(format!("state dimension {n} exceeds the shader's maximum {MAX_STATE}")));
    }
    if ss.a.len() != n * n || ss.b.len() != n || ss.c.len() != n {
        return Err(lifted_error(format!("inconsistent realisation: n {n}, A {} entries, B {}, C {}", ss.a.len(), ss.b.len(), ss.c.len())));
    }
    let Some(first) = columns.first() else {
        return Ok(Vec::new());
    };
    let len = first.len();
    if let Some((j, c)) = columns.iter().enumerate().find(|(_, c)| c.len() != len) {
        return Err(lifted_error(format!("column {j} has {} samples, column 0 has {len}", c.len())));
    }
    if len == 0 {
        return Ok(vec![Vec::new(); columns.len()]);
    }
    let n_cols = columns.len();
    let total = n_cols.checked_mul(len).ok_or_else(|| lifted_error("column count times length overflows"))?;
    let bytes = (total as u64) * 8;
    if bytes > gpu.max_binding || total > u32::MAX as usize {
        return Err(lifted_error(format!(
            "{n_cols} columns of {len} samples ({bytes} bytes) exceed the buffer limit of {} bytes; split the batch",
            gpu.max_binding
        )));
    }
    let groups = n_cols.div_ceil(WORKGROUP);
    if groups > super::MAX_GROUPS {
        return Err(lifted_error(format!("{n_cols} columns need more than {} workgroups; split the batch", super::MAX_GROUPS)));
    }

    let device = &gpu.device;
    let mut model = Vec::with_capacity(n * n + 2 * n + 1);
    model.extend_from_slice(&ss.a);
    model.extend_from_slice(&ss.b);
    model.extend_from_slice(&ss.c);
    model.push(ss.d);
    let mut packed = Vec::with_capacity(total);
    for c in columns {
        packed.extend_from_slice(c);
    }
    let params = Params { n_state: n as u32, n_samples: len as u32, n_cols: n_cols as u32, pad: 0 };

    let scope_v = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let scope_m = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("lifted.wgsl"),
        source: wgpu::ShaderSource::Wgsl(LIFTED_WGSL.into()),
    });
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("lifted filter_columns"),
        layout: None,
        module: &module,
        entry_point: Some("filter_columns"),
        compilation_options: Default::default(),
        cache: None,
    });
    let ubuf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("kilc lifted params"),
        contents: bytemuck::bytes_of(&params),
        usage: wgpu::BufferUsages::UNIFORM,
    });
    let mbuf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("kilc lifted model"),
        contents: bytemuck::cast_slice(&model),
        usage: wgpu::BufferUsages::STORAGE,
    });
    let cbuf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("kilc lifted columns"),
        contents: bytemuck::cast_slice(&packed),
        usage: wgpu::BufferUsages::STORAGE,
    });
    let out = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("kilc lifted output"),
        size: bytes,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    });
    let staging = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("kilc lifted readback"),
        size: bytes,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let layout = pipeline.get_bind_group_layout(0);
    let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("lifted"),
        layout: &layout,
        entries: &[
            wgpu::BindGroupEntry { binding: 0, resource: ubuf.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 1, resource: mbuf.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 2, resource: cbuf.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 3, resource: out.as_entire_binding() },
        ],
    });
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("kilc lifted") });
    {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("lifted"), timestamp_writes: None });
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &bind, &[]);
        pass.dispatch_workgroups(groups as u32, 1, 1);
    }
    enc.copy_buffer_to_buffer(&out, 0, &staging, 0, bytes);
    let values: Vec<f64> =
        gpu.submit_and_read(enc, &staging, scope_v, scope_m, "gpu lifted products", bytemuck::pod_collect_to_vec::<u8, f64>)?;
    Ok(values.chunks_exact(len).map(<[f64]>::to_vec).collect())
}
