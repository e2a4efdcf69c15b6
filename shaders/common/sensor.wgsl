// The paper's sensor model: V_t = R * A with R = sigmoid(k_r (r_max - d)),
// A = sigmoid(k_theta (theta_fov - |dtheta|)), cut to 0 beyond r_cut, and its
// derivative with respect to the pose. CPU twin: src/reference/visibility.rs.

// Largest per-pose visibility, so that log(1 - V) stays finite.
const V_MAX: f32 = 0.999999;
// Below this squared distance the bearing is undefined: dtheta = 0, no angle gradient.
const D2_MIN: f32 = 1e-12;

fn sigmoid(z: f32) -> f32 {
    return 1.0 / (1.0 + exp(-clamp(z, -80.0, 80.0)));
}

// The arguments of the two sigmoids for the cell at offset (dx, dy) at distance d from a pose
// with heading (c, s): (k_r (r_max - d), k_theta (half_fov - |dtheta|), dtheta).
fn sensor_args(dx: f32, dy: f32, d: f32, tiny: bool, c: f32, s: f32) -> vec3<f32> {
    let cr = c * dy - s * dx;
    let dt = c * dx + s * dy;
    let ang = select(atan2(cr, dt), 0.0, tiny);
    return vec3<f32>(params.k_r * (params.r_max - d), params.k_theta * (params.half_fov - abs(ang)), ang);
}

// log(1 - V_t) of the cell centred at (cx, cy) seen from pose (px, py) with heading (c, s),
// V_t capped at V_MAX and 0 beyond r_cut. The two sigmoids share one division: with
// e_r = exp(-z_r) and e_a = exp(-z_a), V = 1 / p with p = (1 + e_r)(1 + e_a), so
// 1 - V = pm1 / p with pm1 = e_r + e_a + e_r e_a (no cancellation near V = 1, and no log1p
// needed near V = 0, where f32 loses only terms below 1e-7). The exponents are clamped to
// +-40 so that p stays finite in f32.
fn pose_log_miss(cx: f32, cy: f32, px: f32, py: f32, c: f32, s: f32) -> f32 {
    let dx = cx - px;
    let dy = cy - py;
    let d2 = dx * dx + dy * dy;
    // a branch, not a select: Mesa 25's llvmpipe skips it where no lane of the SIMD group is
    // in range
    var lm = 0.0;
    if d2 <= params.r_cut * params.r_cut {
        let z = sensor_args(dx, dy, sqrt(d2), d2 < D2_MIN, c, s);
        let e_r = exp(-clamp(z.x, -40.0, 40.0));
        let e_a = exp(-clamp(z.y, -40.0, 40.0));
        lm = log(max((e_r + e_a + e_r * e_a) / ((1.0 + e_r) * (1.0 + e_a)), 1.0 - V_MAX));
    }
    return lm;
}

struct PoseCell {
    v: f32,
    dv_dx: f32,
    dv_dy: f32,
    dv_dtheta: f32,
}

fn sign0(x: f32) -> f32 {
    return select(select(0.0, -1.0, x < 0.0), 1.0, x > 0.0);
}

// V_t and its derivatives with respect to the pose (x, y, theta). (The shared-division form of
// pose_log_miss measured no faster here.)
fn pose_visibility_grad(cx: f32, cy: f32, px: f32, py: f32, c: f32, s: f32) -> PoseCell {
    let dx = cx - px;
    let dy = cy - py;
    let d2 = dx * dx + dy * dy;
    var out = PoseCell(0.0, 0.0, 0.0, 0.0);
    if d2 > params.r_cut * params.r_cut {
        return out;
    }
    let d = sqrt(d2);
    let tiny = d2 < D2_MIN;
    let z = sensor_args(dx, dy, d, tiny, c, s);
    let r = sigmoid(z.x);
    let a = sigmoid(z.y);
    let v = r * a;
    if v >= V_MAX {
        out.v = V_MAX;
        return out;
    }
    out.v = v;
    // dV/dd and dV/dang, then the chain rule to the pose
    let dv_dd = -a * params.k_r * r * (1.0 - r);
    let dv_dang = -r * params.k_theta * a * (1.0 - a) * sign0(z.z);
    let inv_d = select(1.0 / d, 0.0, tiny);
    let inv_d2 = select(1.0 / d2, 0.0, tiny);
    out.dv_dx = dv_dd * (-dx * inv_d) + dv_dang * (dy * inv_d2);
    out.dv_dy = dv_dd * (-dy * inv_d) + dv_dang * (-dx * inv_d2);
    out.dv_dtheta = -dv_dang;
    return out;
}
