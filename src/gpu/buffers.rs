//! Buffer helpers: creation with a size floor, and blocking readback.

use crate::error::{Error, Result};

use super::GpuContext;

/// A storage buffer of at least `size` bytes (wgpu refuses zero-sized bindings).
/// A storage buffer of `size` bytes. A size past one binding of the adapter is never asked
/// of the device (a validation error would poison it): a 16-byte placeholder is made and the
/// size noted, for [`GpuContext::check`] or the caller's [`GpuContext::take_oversize`] to
/// report as bad input.
pub fn storage_buffer(ctx: &GpuContext, label: &str, size: u64) -> wgpu::Buffer {
    let size = if size > ctx.max_binding() {
        ctx.note_oversize(label, size);
        16
    } else {
        size
    };
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.max(16).next_multiple_of(4),
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    })
}

pub fn uniform_buffer(ctx: &GpuContext, label: &str, size: u64) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// Copies `len` bytes at `offset` of `src` back to the host and waits for them.
pub fn read_buffer(ctx: &GpuContext, src: &wgpu::Buffer, offset: u64, len: u64) -> Result<Vec<u8>> {
    if len == 0 {
        return Ok(Vec::new());
    }
    let staging = ctx.scoped("allocating a readback buffer", || {
        ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: len,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    })?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    enc.copy_buffer_to_buffer(src, offset, &staging, 0, len);
    ctx.queue.submit([enc.finish()]);
    let (tx, rx) = std::sync::mpsc::channel();
    staging.slice(..).map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.wait()?;
    rx.recv()
        .map_err(|_| Error::Gpu("readback callback never ran".into()))?
        .map_err(|e| Error::Gpu(format!("mapping a readback buffer: {e}")))?;
    let out = staging.slice(..).get_mapped_range().to_vec();
    staging.unmap();
    Ok(out)
}

/// A storage buffer holding `data`.
pub fn upload(ctx: &GpuContext, label: &str, data: &[f32]) -> wgpu::Buffer {
    let b = storage_buffer(ctx, label, (data.len() * 4) as u64);
    if !data.is_empty() {
        ctx.queue.write_buffer(&b, 0, bytemuck::cast_slice(data));
    }
    b
}

/// A zeroed storage buffer of `n` f32.
pub fn scratch(ctx: &GpuContext, label: &str, n: usize) -> wgpu::Buffer {
    storage_buffer(ctx, label, (n * 4) as u64)
}

/// Reads `n` f32 of `buf` back.
pub fn download(ctx: &GpuContext, buf: &wgpu::Buffer, n: usize) -> Result<Vec<f32>> {
    let raw = read_buffer(ctx, buf, 0, (n * 4) as u64)?;
    Ok(bytemuck::cast_slice(&raw).to_vec())
}
