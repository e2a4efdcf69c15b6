// Bind group of every network kernel (nn_*.wgsl) and sampler kernel (diff_*.wgsl): one
// uniform block of 16 words, six read-only storage buffers and one output. A kernel uses
// the slots it needs; the host binds a dummy buffer to the others (src/kernels/nn.rs).
#import nn_params

@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> src2: array<f32>;
@group(0) @binding(3) var<storage, read> wt: array<f32>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
@group(0) @binding(5) var<storage, read> res: array<f32>;
@group(0) @binding(6) var<storage, read> extra: array<f32>;
@group(0) @binding(7) var<storage, read_write> dst: array<f32>;

#import activations
