//! A kernel family: shaders that share one bind group layout of a typed uniform at binding
//! 0, named read-only storage buffers at 1..=R and one read-write buffer at R + 1, and the
//! dispatches recorded on it. Each family's wrapper names its bindings and owns a `Pod`
//! parameter struct that mirrors the shaders' uniform.

use bytemuck::Pod;

use super::{compile, storage_buffer, uniform_buffer, GpuContext};

/// Workgroups of `wg` invocations for a 1-D grid of `invocations` (a count the caller has
/// checked against the adapter's limits).
pub fn workgroups(invocations: usize, wg: u32) -> u32 {
    u32::try_from(invocations.div_ceil(wg as usize)).expect("workgroup count fits u32")
}

/// The layout and pipelines of one family.
pub struct Family {
    pub layout: wgpu::BindGroupLayout,
    pipelines: Vec<wgpu::ComputePipeline>,
    reads: usize,
    /// Bound in place of an input a dispatch does not read.
    dummy: wgpu::Buffer,
}

/// One recorded dispatch of a family: its parameter buffer, bind group and grid.
pub struct Dispatch {
    pipeline: usize,
    params: wgpu::Buffer,
    bind: wgpu::BindGroup,
    pub groups: [u32; 3],
}

impl Family {
    /// The layout of `reads` read-only inputs and one output, and the pipelines of `kernels`
    /// on it (shader names, in the order [`Family::dispatch`] numbers them).
    pub fn new(ctx: &GpuContext, label: &str, reads: usize, kernels: &[&str]) -> Self {
        let buffer = |binding: u32, ty: wgpu::BufferBindingType| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer { ty, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        };
        let mut entries = vec![buffer(0, wgpu::BufferBindingType::Uniform)];
        entries.extend((1..=reads as u32).map(|b| buffer(b, wgpu::BufferBindingType::Storage { read_only: true })));
        entries.push(buffer(reads as u32 + 1, wgpu::BufferBindingType::Storage { read_only: false }));
        let layout = ctx
            .device
            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(label), entries: &entries });
        let pipelines = kernels.iter().map(|k| compile(&ctx.device, k, &layout)).collect();
        Family { layout, pipelines, reads, dummy: storage_buffer(ctx, "unused input", 16) }
    }

    /// A dispatch of kernel `kernel` with `params` over `inputs` (None: not read) into `output`.
    pub fn dispatch<P: Pod>(
        &self,
        ctx: &GpuContext,
        kernel: usize,
        label: &str,
        params: &P,
        inputs: &[Option<&wgpu::Buffer>],
        output: &wgpu::Buffer,
        groups: [u32; 3],
    ) -> Dispatch {
        assert_eq!(inputs.len(), self.reads, "{label}: one entry per input binding");
        let pbuf = uniform_buffer(ctx, label, std::mem::size_of::<P>() as u64);
        ctx.queue.write_buffer(&pbuf, 0, bytemuck::bytes_of(params));
        let mut entries = vec![wgpu::BindGroupEntry { binding: 0, resource: pbuf.as_entire_binding() }];
        for (i, b) in inputs.iter().enumerate() {
            let b = b.unwrap_or(&self.dummy);
            entries.push(wgpu::BindGroupEntry { binding: i as u32 + 1, resource: b.as_entire_binding() });
        }
        entries.push(wgpu::BindGroupEntry { binding: self.reads as u32 + 1, resource: output.as_entire_binding() });
        let bind = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout: &self.layout,
            entries: &entries,
        });
        Dispatch { pipeline: kernel, params: pbuf, bind, groups }
    }

    /// Records `dispatches` into one compute pass of `enc`.
    pub fn record<'a>(&self, enc: &mut wgpu::CommandEncoder, dispatches: impl IntoIterator<Item = &'a Dispatch>) {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
        for d in dispatches {
            pass.set_pipeline(&self.pipelines[d.pipeline]);
            pass.set_bind_group(0, &d.bind, &[]);
            let [x, y, z] = d.groups;
            pass.dispatch_workgroups(x, y, z);
        }
    }
}

impl Dispatch {
    /// Rewrites the parameters (takes effect at the next submit).
    pub fn set_params<P: Pod>(&self, ctx: &GpuContext, params: &P) {
        ctx.queue.write_buffer(&self.params, 0, bytemuck::bytes_of(params));
    }
}
