// Counter-based normal noise: every (seed, stream, index) gives its own N(0, 1) draw, so
// seeded runs are reproducible without RNG state. CPU twin: src/planner/diffusion/noise.rs.
fn lowbias32(v: u32) -> u32 {
    var x = v;
    x ^= x >> 16u;
    x *= 0x7feb352du;
    x ^= x >> 15u;
    x *= 0x846ca68bu;
    x ^= x >> 16u;
    return x;
}

fn uniform01(seed: u32, stream: u32, idx: u32, j: u32) -> f32 {
    let h = lowbias32(seed ^ lowbias32(stream * 0x9e3779b9u ^ lowbias32(idx * 2u + j)));
    return (f32(h >> 8u) + 0.5) * (1.0 / 16777216.0);
}

fn gauss(seed: u32, stream: u32, idx: u32) -> f32 {
    let u1 = uniform01(seed, stream, idx, 0u);
    let u2 = uniform01(seed, stream, idx, 1u);
    return sqrt(-2.0 * log(u1)) * cos(6.2831853071795864 * u2);
}
