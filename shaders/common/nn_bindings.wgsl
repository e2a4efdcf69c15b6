// The storage bindings of the network kernels (nn_*.wgsl): six inputs (the layer's input,
// a second input concatenated to it, the weights, the bias, the residual, and the
// conditioning rows) and the output. A kernel uses the slots it needs; the host binds a dummy
// buffer to the others (src/kernels/nn/mod.rs). Binding 0 is each kernel's parameter struct
// (src/kernels/nn/params.rs).

@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> src2: array<f32>;
@group(0) @binding(3) var<storage, read> wt: array<f32>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
@group(0) @binding(5) var<storage, read> res: array<f32>;
@group(0) @binding(6) var<storage, read> extra: array<f32>;
@group(0) @binding(7) var<storage, read_write> dst: array<f32>;

#import activations
