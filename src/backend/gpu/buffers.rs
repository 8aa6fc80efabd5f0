//! Buffers and transfers: precision encoding, the statistics cache, submit and read back.
use super::{device_error, GpuBackend, MAX_CACHED_STATS};
use crate::error::{KilcError, Result};
use crate::evidence::Prepared;
use std::collections::HashMap;
use std::hash::{Hash, Hasher};
use wgpu::util::DeviceExt;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Precision {
    F64,
    F32,
}

impl Precision {
    pub(super) fn bytes(self) -> u64 {
        match self {
            Precision::F64 => 8,
            Precision::F32 => 4,
        }
    }
    pub(super) fn encode(self, data: &[f64]) -> Vec<u8> {
        match self {
            Precision::F64 => bytemuck::cast_slice(data).to_vec(),
            Precision::F32 => {
                let v: Vec<f32> = data.iter().map(|&x| x as f32).collect();
                bytemuck::cast_slice(&v).to_vec()
            }
        }
    }
    pub(super) fn decode(self, bytes: &[u8]) -> Vec<f64> {
        match self {
            Precision::F64 => bytemuck::pod_collect_to_vec::<u8, f64>(bytes),
            Precision::F32 => bytemuck::pod_collect_to_vec::<u8, f32>(bytes).into_iter().map(f64::from).collect(),
        }
    }
}

/// A submitted batch whose read-back has been requested but not yet waited for.
pub(crate) struct InFlight {
    index: wgpu::SubmissionIndex,
    staging: wgpu::Buffer,
    rx: std::sync::mpsc::Receiver<std::result::Result<(), wgpu::BufferAsyncError>>,
}

#[derive(Default)]
pub(super) struct State {
    pub(super) stats: HashMap<(usize, usize, u64), wgpu::Buffer>,
    pub(super) scratch: Option<wgpu::Buffer>,
    /// Whether the f32 rule holds, per layout and statistics (see `precision`).
    pub(super) f32_ok: HashMap<(usize, usize, u64), bool>,
}

/// A fingerprint of prepared statistics (their size, scales and factor).
pub(super) fn fingerprint(prep: &Prepared) -> u64 {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    (prep.k, prep.p, prep.n_samples, prep.y_scale.to_bits()).hash(&mut h);
    for x in prep.r.iter().chain(&prep.row_scale) {
        x.to_bits().hash(&mut h);
    }
    h.finish()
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
        let flight = self.submit_for_read(enc, staging.clone(), scope_v, scope_m, what)?;
        self.finish_read(flight, decode)
    }

    /// Submit `enc` and request the mapping of `staging` without waiting: the
    /// device runs while the host goes on (see [`Self::finish_read`]). The error
    /// scopes are checked here (validation and allocation errors are known at
    /// submission).
    pub(crate) fn submit_for_read(
        &self,
        enc: wgpu::CommandEncoder,
        staging: wgpu::Buffer,
        scope_v: wgpu::ErrorScopeGuard,
        scope_m: wgpu::ErrorScopeGuard,
        what: &str,
    ) -> Result<InFlight> {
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
        Ok(InFlight { index, staging, rx })
    }

    /// Wait for a submission of [`Self::submit_for_read`] and decode its read-back.
    pub(crate) fn finish_read<T>(&self, flight: InFlight, decode: impl FnOnce(&[u8]) -> T) -> Result<T> {
        self.device
            .poll(wgpu::PollType::Wait { submission_index: Some(flight.index), timeout: None })
            .map_err(|e| device_error(format!("waiting for {}: {e}", self.info.name)))?;
        flight
            .rx
            .recv()
            .map_err(|_| device_error("read-back callback dropped"))?
            .map_err(|e| device_error(format!("read-back from {} failed: {e}", self.info.name)))?;
        let value = {
            let view = flight.staging.get_mapped_range(..).map_err(|e| device_error(format!("read-back mapping: {e}")))?;
            decode(&view)
        };
        flight.staging.unmap();
        Ok(value)
    }

    /// The statistics buffer of a layout (uploaded on first use).
    pub(super) fn stats_buffer(&self, state: &mut State, layout: (usize, usize), prep: &Prepared) -> wgpu::Buffer {
        let key = (layout.0, layout.1, fingerprint(prep));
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
}
