// Bind group of the sampler kernels (diff_*.wgsl): one DiffParams uniform, the sample x_t and
// predicted noise eps (B, C, T), the start channels (B, C), the pose gradient dJ/d(x, y,
// theta, 0) per pose (B T, 4), and the output. A kernel reads the inputs it needs; the host
// binds a dummy buffer to the others (src/planner/diffusion/kernels.rs).

// keep in sync with DiffParams in src/planner/diffusion/kernels.rs
struct DiffParams {
    // diff_init, diff_step: B C T values; diff_poses: B T poses
    n: u32,
    channels: u32,
    horizon: u32,
    seed: u32,
    stream: u32,
    flags: u32,
    sqrt_abar: f32,
    sqrt_one_minus_abar: f32,
    // x_prev = a x0 + c x + d eps_hat + sigma z
    a: f32,
    c: f32,
    d: f32,
    sigma: f32,
    // guidance scale times the step's posterior variance
    scale: f32,
    width: f32,
    height: f32,
    smooth_scale: f32,
}

// flags
const DIFF_INPAINT: u32 = 1u;
const DIFF_GUIDANCE: u32 = 2u;
const DIFF_NOISE: u32 = 4u;
const DIFF_SMOOTH: u32 = 8u;

@group(0) @binding(0) var<uniform> prm: DiffParams;
@group(0) @binding(1) var<storage, read> x_t: array<f32>;
@group(0) @binding(2) var<storage, read> eps: array<f32>;
@group(0) @binding(3) var<storage, read> starts: array<f32>;
@group(0) @binding(4) var<storage, read> pose_grad: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

// The predicted x0 = (x_t - s1m eps) / sab at i, clipped to the data's range: the map,
// [-0.5, 0.5], for the position channels 0 and 1, [-1, 1] for the heading's sin and cos.
fn x0_at(i: u32) -> f32 {
    let lim = select(1.0, 0.5, (i / prm.horizon) % prm.channels < 2u);
    return clamp((x_t[i] - prm.sqrt_one_minus_abar * eps[i]) / prm.sqrt_abar, -lim, lim);
}
