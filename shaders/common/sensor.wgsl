// The paper's sensor model: V_t = R * A with R = sigmoid(k_r (r_max - d)),
// A = sigmoid(k_theta (theta_fov - |dtheta|)), cut to 0 beyond r_cut, and its
// derivative with respect to the pose. CPU twin: src/reference/visibility.rs.

// Largest per-pose visibility, so that log(1 - V) stays finite.
const V_MAX: f32 = 0.999999;
// Below this squared distance the bearing is undefined: dtheta = 0, no angle gradient.
const D2_MIN: f32 = 1e-12;

// |atan2(y, x)| in [0, pi]: t = min / max of |x|, |y| in [0, 1], atan(t) by an odd polynomial
// of degree 13 (least-maximum fit made for this kernel, error below 4e-7 rad in f32), then
// the octant fix-ups. One division, against the two of the built-in atan2 on llvmpipe.
fn abs_atan2(y: f32, x: f32) -> f32 {
    let ax = abs(x);
    let ay = abs(y);
    let t = min(ax, ay) / max(max(ax, ay), 1e-30);
    let t2 = t * t;
    var p = 0.0068117669;
    p = p * t2 - 0.033604141;
    p = p * t2 + 0.079623587;
    p = p * t2 - 0.13233337;
    p = p * t2 + 0.19807814;
    p = p * t2 - 0.33317369;
    p = p * t2 + 0.99999613;
    p *= t;
    let a = select(p, 1.5707963 - p, ay > ax);
    return select(a, 3.1415927 - a, x < 0.0);
}

// 1 - V_t of the cell centred at (cx, cy) seen from pose (px, py) with heading (c, s): V_t
// capped at V_MAX, and 1 beyond r_cut. With e_r = exp(-z_r) and e_a = exp(-z_a), V = 1 / p
// with p = (1 + e_r)(1 + e_a), so 1 - V = pm1 / p with pm1 = e_r + e_a + e_r e_a (no
// cancellation near V = 1). vis_forward multiplies these factors and takes one log per cell
// and trajectory (miss_log) instead of a log per pair. The exponents are clamped to +-40 so
// that p stays finite in f32.
fn pose_miss(cx: f32, cy: f32, px: f32, py: f32, c: f32, s: f32) -> f32 {
    let dx = cx - px;
    let dy = cy - py;
    let d2 = dx * dx + dy * dy;
    // a branch, not a select: Mesa 25's llvmpipe skips it where no lane of the SIMD group is
    // in range
    var m = 1.0;
    if d2 <= params.r_cut * params.r_cut {
        let ang = select(abs_atan2(c * dy - s * dx, c * dx + s * dy), 0.0, d2 < D2_MIN);
        let e_r = exp(clamp(params.k_r * (sqrt(d2) - params.r_max), -40.0, 40.0));
        let e_a = exp(clamp(params.k_theta * (ang - params.half_fov), -40.0, 40.0));
        m = max((e_r + e_a + e_r * e_a) / ((1.0 + e_r) * (1.0 + e_a)), 1.0 - V_MAX);
    }
    return m;
}

// log of a product of pose_miss factors. Where it underflows (1 - V_b below 1e-37 in f32,
// that is V_b = 1 to f32 either way) the log stays at log(1e-37), as vis_union does with 1e-30.
fn miss_log(prod: f32) -> f32 {
    return log(max(prod, 1e-37));
}

fn sign0(x: f32) -> f32 {
    return select(select(0.0, -1.0, x < 0.0), 1.0, x > 0.0);
}

// wq / (1 - V_t) times the derivative of V_t with respect to the pose (x, y, theta), for the
// cell centred at (cx, cy) seen from pose (px, py) with heading (c, s); 0 where V_t is cut
// (beyond r_cut) or capped (V_t >= V_MAX). With e_r, e_a, p and pm1 as in pose_miss,
// R = 1 / (1 + e_r), A = 1 / (1 + e_a) and 1 - V = pm1 / p, so
//   wq / (1 - V) dV/dd   = -k_r     e_r (1 + e_a) u,
//   wq / (1 - V) dV/dang = -k_theta e_a (1 + e_r) u sign(ang),  u = wq / ((1 + e_r)(1 + e_a) pm1):
// one division for the two sigmoids and the weight. The exponents are clamped to +-20 so that
// the denominator stays finite (V_t changes by less than 3e-9 where that binds).
fn pose_grad_weighted(cx: f32, cy: f32, px: f32, py: f32, c: f32, s: f32, wq: f32) -> vec3<f32> {
    let dx = cx - px;
    let dy = cy - py;
    let d2 = dx * dx + dy * dy;
    if d2 > params.r_cut * params.r_cut {
        return vec3<f32>(0.0);
    }
    let tiny = d2 < D2_MIN;
    let inv_d = select(inverseSqrt(d2), 0.0, tiny);
    let inv_d2 = inv_d * inv_d;
    let cr = c * dy - s * dx;
    let dt = c * dx + s * dy;
    let ang = select(abs_atan2(cr, dt), 0.0, tiny);
    // the sign of dtheta; on the heading ray behind the pose (a corner of |dtheta|, where the
    // twin takes a one-sided derivative) it is 0
    let sgn = sign0(cr);
    let e_r = exp(clamp(params.k_r * (d2 * inv_d - params.r_max), -20.0, 20.0));
    let e_a = exp(clamp(params.k_theta * (ang - params.half_fov), -20.0, 20.0));
    let opr = 1.0 + e_r;
    let opa = 1.0 + e_a;
    let pm1 = e_r + e_a + e_r * e_a;
    let den = opr * opa;
    if pm1 <= (1.0 - V_MAX) * den {
        return vec3<f32>(0.0);
    }
    let u = wq / (den * pm1);
    let gd = -params.k_r * e_r * opa * u;
    let ga = -params.k_theta * e_a * opr * u * sgn;
    return vec3<f32>(gd * (-dx * inv_d) + ga * (dy * inv_d2), gd * (-dy * inv_d) + ga * (-dx * inv_d2), -ga);
}
