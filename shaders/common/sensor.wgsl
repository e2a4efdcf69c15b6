// The paper's sensor model: V_t = R * A with R = sigmoid(k_r (r_max - d)),
// A = sigmoid(k_theta (theta_fov - |dtheta|)), cut to 0 beyond r_cut, and its
// derivative with respect to the pose. CPU twin: src/reference/visibility.rs.

// Largest per-pose visibility, so that log(1 - V) stays finite.
const V_MAX: f32 = 0.999999;
// Below this squared distance the bearing is undefined: dtheta = 0, no angle gradient.
const D2_MIN: f32 = 1e-12;

// The sensor constants, read from params once per invocation (sensor_k) and passed to the
// pair functions (on llvmpipe every read of the uniform buffer is a bounds-checked scalar
// load, which the compiler cannot hoist out of a loop). The exponents are taken in base 2:
// exp(z) is exp2(z log2 e), so the log2 e is folded into the constants once.
struct SensorK {
    k_r: f32,
    k_theta: f32,
    r_cut2: f32,   // r_cut squared
    kr2: f32,      // k_r log2 e
    kr2_rmax: f32, // k_r log2 e r_max
    kt2: f32,      // k_theta log2 e
    kt2_hf: f32,   // k_theta log2 e half_fov
    kt2_pi_hf: f32,  // k_theta log2 e (pi - half_fov)
    kt2_hpi_hf: f32, // k_theta log2 e (pi / 2 - half_fov)
}

const LOG2E: f32 = 1.4426950;
// Clamps of the exponents: +-40 and +-20 in natural units, times log2 e.
const LIM40: f32 = 57.707802;
const LIM20: f32 = 28.853901;

fn sensor_k() -> SensorK {
    return SensorK(params.k_r, params.k_theta, params.r_cut * params.r_cut, params.k_r * LOG2E,
                   params.k_r * LOG2E * params.r_max, params.k_theta * LOG2E,
                   params.k_theta * LOG2E * params.half_fov,
                   params.k_theta * LOG2E * (3.1415927 - params.half_fov),
                   params.k_theta * LOG2E * (1.5707963 - params.half_fov));
}

// k.kt2 (|atan2(y, x)| - half_fov), the field-of-view logit in base 2 (with its sign
// flipped: A = 1 / (1 + exp2(this))). |atan2| in [0, pi] is off + sg atan(t) with
// t = min / max of |x|, |y| in [0, 1] and off, sg from the octant; atan(t) = t P(t^2) with
// P of degree 6 (a least-maximum fit made for this kernel: error below 4e-7 rad in f32),
// evaluated in Estrin's form and with the octant and the scale folded into its last
// product, so that the chain from the division to the exponent is short: on llvmpipe the
// pair is bound by the latency of this chain more than by its operation count. One
// division, against the two of the built-in atan2 on llvmpipe.
fn fov_logit2(k: SensorK, y: f32, x: f32) -> f32 {
    let ax = abs(x);
    let ay = abs(y);
    let swap = ay > ax;
    let neg = x < 0.0;
    // min / max by selects (llvmpipe's min and max of two variables add a NaN fix-up each),
    // and + 1e-30 against 0 / 0 at the pose itself
    let t = select(ay, ax, swap) / (select(ax, ay, swap) + 1e-30);
    let base = select(select(-k.kt2_hf, k.kt2_pi_hf, neg), k.kt2_hpi_hf, swap);
    let ksg = select(k.kt2, -k.kt2, swap != neg);
    let t2 = t * t;
    let t4 = t2 * t2;
    let q0 = 0.99999613 - 0.33317369 * t2;
    let q1 = 0.19807814 - 0.13233337 * t2;
    let q2 = 0.079623587 - 0.033604141 * t2;
    let r1 = q2 + 0.0068117669 * t4;
    let pl = (q0 + q1 * t4) + r1 * (t4 * t4);
    return base + (ksg * t) * pl;
}

// 1 - V_t of the cell centred at (cx, cy) seen from pose (px, py) with heading (c, s), given
// dx = cx - px, dy = cy - py and d2 = dx^2 + dy^2: V_t capped at V_MAX (no cut here). With
// e_r = exp(-z_r) and e_a = exp(-z_a), V = 1 / p with p = (1 + e_r)(1 + e_a), so 1 - V =
// pm1 / p with pm1 = e_r + e_a + e_r e_a (no cancellation near V = 1). The exponents are
// clamped to +-40 so that p stays finite in f32.
fn miss_factor(k: SensorK, dx: f32, dy: f32, d2: f32, c: f32, s: f32) -> f32 {
    // dtheta = 0 where the bearing is undefined
    let za = select(fov_logit2(k, c * dy - s * dx, c * dx + s * dy), -k.kt2_hf, d2 < D2_MIN);
    let e_r = exp2(clamp(k.kr2 * sqrt(d2) - k.kr2_rmax, -LIM40, LIM40));
    let e_a = exp2(clamp(za, -LIM40, LIM40));
    return max((e_a * (1.0 + e_r) + e_r) / ((1.0 + e_r) * (1.0 + e_a)), 1.0 - V_MAX);
}

// 1 - V_t of a cell at (dx, dy) from a pose with heading (c, s), 1 beyond r_cut: no branch.
fn pose_miss(k: SensorK, dx: f32, dy: f32, c: f32, s: f32) -> f32 {
    let d2 = dx * dx + dy * dy;
    return select(1.0, miss_factor(k, dx, dy, d2, c, s), d2 <= k.r_cut2);
}

// pose_miss of the two cells (cx, cy0) and (cx, cy1) of a column, seen from pose (px, py)
// with heading (c, s). vis_forward and vis_forward_sg multiply these factors
// and takes one log per cell and trajectory (miss_log) instead of a log per pair. One branch
// for both cells (Mesa 25's llvmpipe skips it where no lane of the SIMD group has either
// cell in range), and none inside it: the two cells' chains are then one block, which the
// compiler interleaves.
fn pose_miss_pair(k: SensorK, cx: f32, cy0: f32, cy1: f32, px: f32, py: f32, c: f32, s: f32) -> vec2<f32> {
    let dx = cx - px;
    let dy = vec2<f32>(cy0, cy1) - py;
    let d2 = dx * dx + dy * dy;
    let near = d2 <= vec2<f32>(k.r_cut2);
    var m = vec2<f32>(1.0);
    if near.x | near.y {
        let f = vec2<f32>(miss_factor(k, dx, dy.x, d2.x, c, s), miss_factor(k, dx, dy.y, d2.y, c, s));
        m = select(vec2<f32>(1.0), f, near);
    }
    return m;
}

// log of a product of pose_miss_pair factors. Where it underflows (1 - V_b below 1e-37 in f32,
// that is V_b = 1 to f32 either way) the log stays at log(1e-37), as vis_union does with 1e-30.
const MISS_FLOOR: f32 = 1e-37;

fn miss_log(prod: f32) -> f32 {
    return log(max(prod, MISS_FLOOR));
}

fn miss_log4(prod: vec4<f32>) -> vec4<f32> {
    return log(max(prod, vec4<f32>(MISS_FLOOR)));
}

fn sign0(x: f32) -> f32 {
    return select(select(0.0, -1.0, x < 0.0), 1.0, x > 0.0);
}

// wq / (1 - V_t) times the derivative of V_t with respect to the pose (x, y, theta), for the
// cell centred at (cx, cy) seen from pose (px, py) with heading (c, s); 0 where V_t is cut
// (beyond r_cut), capped (V_t >= V_MAX) or the bearing undefined (d2 < D2_MIN, where the
// twin's gradient is 0 too). With e_r, e_a, p and pm1 as in miss_factor, R = 1 / (1 + e_r),
// A = 1 / (1 + e_a) and 1 - V = pm1 / p, so with u = wq / ((1 + e_r)(1 + e_a) pm1)
//   wq / (1 - V) dV/dd   = -k_r     e_r (1 + e_a) u,
//   wq / (1 - V) dV/dang = -k_theta e_a (1 + e_r) u sign(ang),
// and with dd/d(x, y) = -(dx, dy) / d, dang/d(x, y) = (dy, -dx) / d2 and dang/dtheta = -1
// every term is r = u / d2 times a product: one division for the two sigmoids, the weight
// and the chain rule. The exponents are clamped to +-20 so that the denominator stays
// finite (V_t changes by less than 3e-9 where that binds). No branch (the cut is a select):
// the pairs of a loop body then form one block whose chains the compiler interleaves.
fn pose_grad_weighted(k: SensorK, cx: f32, cy: f32, px: f32, py: f32, c: f32, s: f32, wq: f32) -> vec3<f32> {
    let dx = cx - px;
    let dy = cy - py;
    let d2 = dx * dx + dy * dy;
    let d = sqrt(d2);
    let cr = c * dy - s * dx;
    let e_r = exp2(clamp(k.kr2 * d - k.kr2_rmax, -LIM20, LIM20));
    let e_a = exp2(clamp(fov_logit2(k, cr, c * dx + s * dy), -LIM20, LIM20));
    let opr = 1.0 + e_r;
    let opa = 1.0 + e_a;
    let pm1 = e_a * opr + e_r;
    let live = pm1 > (1.0 - V_MAX) * (opr * opa) && d2 >= D2_MIN && d2 <= k.r_cut2;
    // (the products ordered so that those of e_r, the earlier exponent, come first)
    let r = select(0.0, wq / (opa * (opr * d2) * pm1), live);
    // a = -dJ/dd / d; b = dJ/dang / d2, signed as dtheta (0 on the heading ray behind
    // the pose, a corner of |dtheta| where the twin takes a one-sided derivative)
    let a = k.k_r * e_r * opa * d * r;
    let b = -k.k_theta * e_a * opr * sign0(cr) * r;
    return vec3<f32>(a * dx + b * dy, a * dy - b * dx, -b * d2);
}
