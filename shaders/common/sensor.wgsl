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

// log(1 + x) accurate for small |x| (Goldberg's trick); a select, not a branch, so SIMD
// adapters do not pay for both sides.
fn log1p_(x: f32) -> f32 {
    let u = 1.0 + x;
    return select(log(u) * (x / (u - 1.0)), x, u == 1.0);
}

struct PoseCell {
    v: f32,
    dv_dx: f32,
    dv_dy: f32,
    dv_dtheta: f32,
}

// Visibility of the cell centred at (cx, cy) from pose (px, py) with heading (c, s).
fn pose_visibility(cx: f32, cy: f32, px: f32, py: f32, c: f32, s: f32) -> f32 {
    let dx = cx - px;
    let dy = cy - py;
    let d2 = dx * dx + dy * dy;
    let d = sqrt(d2);
    let r = sigmoid(params.k_r * (params.r_max - d));
    let cr = c * dy - s * dx;
    let dt = c * dx + s * dy;
    let ang = select(atan2(cr, dt), 0.0, d2 < D2_MIN);
    let a = sigmoid(params.k_theta * (params.half_fov - abs(ang)));
    let v = min(r * a, V_MAX);
    return select(v, 0.0, d2 > params.r_cut * params.r_cut);
}

fn sign0(x: f32) -> f32 {
    return select(select(0.0, -1.0, x < 0.0), 1.0, x > 0.0);
}

fn pose_visibility_grad(cx: f32, cy: f32, px: f32, py: f32, c: f32, s: f32) -> PoseCell {
    let dx = cx - px;
    let dy = cy - py;
    let d2 = dx * dx + dy * dy;
    var out = PoseCell(0.0, 0.0, 0.0, 0.0);
    if d2 > params.r_cut * params.r_cut {
        return out;
    }
    let d = sqrt(d2);
    let r = sigmoid(params.k_r * (params.r_max - d));
    let cr = c * dy - s * dx;
    let dt = c * dx + s * dy;
    let tiny = d2 < D2_MIN;
    let ang = select(atan2(cr, dt), 0.0, tiny);
    let a = sigmoid(params.k_theta * (params.half_fov - abs(ang)));
    let v = r * a;
    if v >= V_MAX {
        out.v = V_MAX;
        return out;
    }
    out.v = v;
    // dV/dd and dV/dang, then the chain rule to the pose
    let dv_dd = -a * params.k_r * r * (1.0 - r);
    let dv_dang = -r * params.k_theta * a * (1.0 - a) * sign0(ang);
    let inv_d = select(1.0 / d, 0.0, tiny);
    let inv_d2 = select(1.0 / d2, 0.0, tiny);
    out.dv_dx = dv_dd * (-dx * inv_d) + dv_dang * (dy * inv_d2);
    out.dv_dy = dv_dd * (-dy * inv_d) + dv_dang * (-dx * inv_d2);
    out.dv_dtheta = -dv_dang;
    return out;
}
