// Quadrotor flight, one invocation per drone: `substeps` RK4 steps of dt, the geometric
// controller evaluated at the start of each step and held over it (as src/sim/mod.rs, the
// f64 CPU twin). `states`: 24 f32 per drone: p(3) v(3) euler(3) body rates(3) motor
// thrusts(4) last commands(4) step count (time = steps dt, exact in f32), path segment, 2 spare.
// Mode SIM_FIXED: `setpoints`, 4 f32 per drone: x, y, z, yaw (velocity and acceleration zero).
// Mode SIM_PATHS: waypoint following as src/sim/path.rs: `vertices`, 8 f32 each (x, y, z, yaw,
// cumulative length, 3 spare), `paths`, 8 f32 per drone (first vertex, vertex count, length,
// cruise speed, acceleration, acceleration time, cruise time, spare). `airframe`: mass, arm,
// Jx, Jy, Jz, c = torque/thrust coefficient, min, max thrust, motor tau, kp(3), kv(3), kr(3),
// kw(3), max_accel, max_speed, drag. `wind`, 8 f32 per drone: mean air velocity east, north
// (m/s), gust amplitudes east, north, gust frequencies (Hz) and phases: held over each step,
// it pushes the drone by drag / mass * (wind - v).

// keep in sync with SimParams in src/sim/gpu.rs
struct SimParams {
    drones: u32,
    substeps: u32,
    dt: f32,
    mode: u32,
}

const SIM_FIXED: u32 = 0u;
const SIM_PATHS: u32 = 1u;

@group(0) @binding(0) var<uniform> prm: SimParams;
@group(0) @binding(1) var<storage, read> vertices: array<f32>;
@group(0) @binding(2) var<storage, read> paths: array<f32>;
@group(0) @binding(3) var<storage, read> setpoints: array<f32>;
@group(0) @binding(4) var<storage, read> airframe: array<f32>;
@group(0) @binding(5) var<storage, read> wind: array<f32>;
@group(0) @binding(6) var<storage, read_write> states: array<f32>;

const G: f32 = 9.81;

struct St {
    p: vec3<f32>,
    v: vec3<f32>,
    e: vec3<f32>,
    w: vec3<f32>,
    m: vec4<f32>,
}

fn af(i: u32) -> f32 {
    return airframe[i];
}

fn af3(i: u32) -> vec3<f32> {
    return vec3<f32>(airframe[i], airframe[i + 1u], airframe[i + 2u]);
}

// Rotation body -> world of ZYX Euler angles (roll e.x, pitch e.y, yaw e.z); columns.
fn rot(e: vec3<f32>) -> mat3x3<f32> {
    let sf = sin(e.x);
    let cf = cos(e.x);
    let st = sin(e.y);
    let ct = cos(e.y);
    let sp = sin(e.z);
    let cp = cos(e.z);
    return mat3x3<f32>(
        vec3<f32>(cp * ct, sp * ct, -st),
        vec3<f32>(cp * st * sf - sp * cf, sp * st * sf + cp * cf, ct * sf),
        vec3<f32>(cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf),
    );
}

fn thrusts(t: f32, tau: vec3<f32>) -> vec4<f32> {
    let d = af(1u) * 0.70710678118654752;
    let c = af(5u);
    let a = t / 4.0;
    let bx = tau.x / (4.0 * d);
    let by = tau.y / (4.0 * d);
    var bz = 0.0;
    if c > 0.0 {
        bz = tau.z / (4.0 * c);
    }
    return vec4<f32>(a + bx - by + bz, a + bx + by - bz, a - bx + by + bz, a - bx - by - bz);
}

struct Sp {
    p: vec3<f32>,
    v: vec3<f32>,
    a: vec3<f32>,
    yaw: f32,
}

// The trapezoidal reference of drone i at time t (twin: PathRef::setpoint); seg is the cached
// segment, moved forward.
fn path_setpoint(i: u32, t: f32, seg: ptr<function, u32>) -> Sp {
    let info = i * 8u;
    let off = u32(paths[info]);
    let count = u32(paths[info + 1u]);
    let len = paths[info + 2u];
    let vmax = paths[info + 3u];
    let amax = paths[info + 4u];
    let ta = paths[info + 5u];
    let tc = paths[info + 6u];
    var s = 0.0;
    var v = 0.0;
    var a = 0.0;
    if t <= 0.0 {
    } else if t < ta {
        s = 0.5 * amax * t * t;
        v = amax * t;
        a = amax;
    } else if t < ta + tc {
        s = 0.5 * amax * ta * ta + vmax * (t - ta);
        v = vmax;
    } else if t < 2.0 * ta + tc {
        let u = 2.0 * ta + tc - t;
        s = len - 0.5 * amax * u * u;
        v = amax * u;
        a = -amax;
    } else {
        s = len;
    }
    let last = count - 1u;
    if last == 0u {
        let q = off * 8u;
        return Sp(vec3<f32>(vertices[q], vertices[q + 1u], vertices[q + 2u]), vec3<f32>(0.0), vec3<f32>(0.0), vertices[q + 3u]);
    }
    while *seg + 1u < last && vertices[(off + *seg + 1u) * 8u + 4u] <= s {
        *seg += 1u;
    }
    let q0 = (off + *seg) * 8u;
    let q1 = q0 + 8u;
    let p0 = vec3<f32>(vertices[q0], vertices[q0 + 1u], vertices[q0 + 2u]);
    let p1 = vec3<f32>(vertices[q1], vertices[q1 + 1u], vertices[q1 + 2u]);
    let l = vertices[q1 + 4u] - vertices[q0 + 4u];
    var u = 0.0;
    var dir = vec3<f32>(0.0);
    if l > 0.0 {
        u = clamp((s - vertices[q0 + 4u]) / l, 0.0, 1.0);
        dir = (p1 - p0) / l;
    }
    var yaw = vertices[q1 + 3u];
    if *seg == 0u {
        yaw = vertices[q0 + 3u];
    }
    return Sp(p0 + u * (p1 - p0), dir * v, dir * a, yaw);
}

fn control(s: St, sp: Sp) -> vec4<f32> {
    let m = af(0u);
    let kp = af3(9u);
    let kv = af3(12u);
    let kr = af3(15u);
    let kw = af3(18u);
    let max_accel = af(21u);
    let max_speed = af(22u);
    let ep = s.p - sp.p;
    var dv = -kp / kv * ep;
    let n = length(dv);
    if n > max_speed {
        dv = dv * (max_speed / n);
    }
    var acc = kv * (sp.v + dv - s.v) + sp.a;
    let h = length(acc.xy);
    if h > max_accel {
        acc = vec3<f32>(acc.xy * (max_accel / h), acc.z);
    }
    acc.z = clamp(acc.z, -0.8 * G, max_accel);
    let f_des = m * vec3<f32>(acc.x, acc.y, acc.z + G);
    let r = rot(s.e);
    let thrust = max(dot(f_des, r[2]), 0.0);
    let b3d = f_des / max(length(f_des), 1e-9);
    let b1c = vec3<f32>(cos(sp.yaw), sin(sp.yaw), 0.0);
    let c = cross(b3d, b1c);
    let b2d = c / max(length(c), 1e-9);
    let b1d = cross(b2d, b3d);
    let rd = mat3x3<f32>(b1d, b2d, b3d);
    let m_err = transpose(rd) * r;
    let er = 0.5 * vec3<f32>(m_err[1][2] - m_err[2][1], m_err[2][0] - m_err[0][2], m_err[0][1] - m_err[1][0]);
    let j = af3(2u);
    let gyro = cross(s.w, j * s.w);
    let tau = -kr * er - kw * s.w + gyro;
    return clamp(thrusts(thrust, tau), vec4<f32>(af(6u)), vec4<f32>(af(7u)));
}

// The air velocity at drone i at time t (twin: Wind::at).
fn wind_at(i: u32, t: f32) -> vec3<f32> {
    let o = i * 8u;
    let tau = 6.283185307179586;
    return vec3<f32>(
        wind[o] + wind[o + 2u] * sin(tau * wind[o + 4u] * t + wind[o + 6u]),
        wind[o + 1u] + wind[o + 3u] * sin(tau * wind[o + 5u] * t + wind[o + 7u]),
        0.0,
    );
}

fn deriv(s: St, cmd: vec4<f32>, air: vec3<f32>) -> St {
    let m = af(0u);
    let tau_m = af(8u);
    var f = cmd;
    if tau_m > 0.0 {
        f = s.m;
    }
    let d = af(1u) * 0.70710678118654752;
    let c = af(5u);
    let t = f.x + f.y + f.z + f.w;
    let tq = vec3<f32>(d * (f.x + f.y - f.z - f.w), d * (-f.x + f.y + f.z - f.w), c * (f.x - f.y + f.z - f.w));
    let r = rot(s.e);
    let acc = r[2] * (t / m) - vec3<f32>(0.0, 0.0, G) + af(23u) / m * (air - s.v);
    let sf = sin(s.e.x);
    let cf = cos(s.e.x);
    let ct = cos(s.e.y);
    let tt = tan(s.e.y);
    let ed = vec3<f32>(s.w.x + sf * tt * s.w.y + cf * tt * s.w.z, cf * s.w.y - sf * s.w.z, (sf * s.w.y + cf * s.w.z) / ct);
    let j = af3(2u);
    let wd = (tq - cross(s.w, j * s.w)) / j;
    var md = vec4<f32>(0.0);
    if tau_m > 0.0 {
        md = (cmd - s.m) / tau_m;
    }
    return St(s.v, acc, ed, wd, md);
}

fn axpy(s: St, k: St, h: f32) -> St {
    return St(s.p + h * k.p, s.v + h * k.v, s.e + h * k.e, s.w + h * k.w, s.m + h * k.m);
}

// invocations per workgroup (the host sizes its grids by it)
const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= prm.drones {
        return;
    }
    let o = i * 24u;
    var s = St(
        vec3<f32>(states[o], states[o + 1u], states[o + 2u]),
        vec3<f32>(states[o + 3u], states[o + 4u], states[o + 5u]),
        vec3<f32>(states[o + 6u], states[o + 7u], states[o + 8u]),
        vec3<f32>(states[o + 9u], states[o + 10u], states[o + 11u]),
        vec4<f32>(states[o + 12u], states[o + 13u], states[o + 14u], states[o + 15u]),
    );
    let fixed = Sp(vec3<f32>(setpoints[i * 4u], setpoints[i * 4u + 1u], setpoints[i * 4u + 2u]), vec3<f32>(0.0), vec3<f32>(0.0), setpoints[i * 4u + 3u]);
    let dt = prm.dt;
    let mode = prm.mode;
    var steps = u32(states[o + 20u]);
    var seg = u32(states[o + 21u]);
    var cmd = vec4<f32>(0.0);
    for (var k = 0u; k < prm.substeps; k++) {
        var sp = fixed;
        if mode == SIM_PATHS {
            sp = path_setpoint(i, f32(steps) * dt, &seg);
        }
        cmd = control(s, sp);
        let air = wind_at(i, f32(steps) * dt);
        let k1 = deriv(s, cmd, air);
        let k2 = deriv(axpy(s, k1, 0.5 * dt), cmd, air);
        let k3 = deriv(axpy(s, k2, 0.5 * dt), cmd, air);
        let k4 = deriv(axpy(s, k3, dt), cmd, air);
        s = St(
            s.p + dt / 6.0 * (k1.p + 2.0 * k2.p + 2.0 * k3.p + k4.p),
            s.v + dt / 6.0 * (k1.v + 2.0 * k2.v + 2.0 * k3.v + k4.v),
            s.e + dt / 6.0 * (k1.e + 2.0 * k2.e + 2.0 * k3.e + k4.e),
            s.w + dt / 6.0 * (k1.w + 2.0 * k2.w + 2.0 * k3.w + k4.w),
            s.m + dt / 6.0 * (k1.m + 2.0 * k2.m + 2.0 * k3.m + k4.m),
        );
        steps += 1u;
    }
    let vals = array<f32, 24>(s.p.x, s.p.y, s.p.z, s.v.x, s.v.y, s.v.z, s.e.x, s.e.y, s.e.z, s.w.x, s.w.y, s.w.z,
        s.m.x, s.m.y, s.m.z, s.m.w, cmd.x, cmd.y, cmd.z, cmd.w, f32(steps), f32(seg), 0.0, 0.0);
    for (var k = 0u; k < 24u; k++) {
        states[o + k] = vals[k];
    }
}
