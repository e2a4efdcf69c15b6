// The parameter block of every network and sampler kernel: 16 words in one uniform buffer at
// binding 0, written per op by src/kernels/nn.rs (Words); word i as u32 / as f32.
struct NnParams {
    w: array<vec4<u32>, 4>,
}

@group(0) @binding(0) var<uniform> prm: NnParams;

fn pu(i: u32) -> u32 {
    return prm.w[i / 4u][i % 4u];
}

fn pf(i: u32) -> f32 {
    return bitcast<f32>(prm.w[i / 4u][i % 4u]);
}
