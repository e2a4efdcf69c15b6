//! Quadrotor simulation (the paper's simulation section): the 12-state rigid-body model with
//! four motors on an X frame, a geometric (Lee / Mellinger) controller on SO(3), and RK4 at a
//! fixed step. This is the f64 CPU model; units are SI, world frame ENU (z up), body frame
//! x forward, y left, z up; Euler angles ZYX (yaw psi, pitch theta, roll phi).

pub mod gpu;
pub mod path;

use serde::Deserialize;

use crate::error::{Error, Result};

pub const GRAVITY: f64 = 9.81;

/// Airframe and controller parameters; `airframe.toml` files use these field names. The
/// default is a 1.5 kg, 0.25 m-arm X quadrotor with 8 N motors (thrust-to-weight 2.2).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Airframe {
    /// Mass, kg.
    pub mass: f64,
    /// Arm length (centre to motor), m.
    pub arm: f64,
    /// Principal moments of inertia Jxx, Jyy, Jzz, kg m^2.
    pub inertia: [f64; 3],
    /// Rotor thrust coefficient, N / (rad/s)^2 (motor commands are thrusts; this gives the
    /// rotor speeds reported).
    pub thrust_coeff: f64,
    /// Rotor drag-torque coefficient, N m / (rad/s)^2; yaw torque = torque_coeff / thrust_coeff
    /// times thrust.
    pub torque_coeff: f64,
    /// Motor thrust limits, N.
    pub min_thrust: f64,
    pub max_thrust: f64,
    /// First-order motor time constant, s (0 = motors follow commands at once).
    pub motor_tau: f64,
    /// Position and velocity gains (per kg: multiplied by the mass), attitude and rate gains.
    pub kp: [f64; 3],
    pub kv: [f64; 3],
    pub kr: [f64; 3],
    pub kw: [f64; 3],
    /// Largest commanded horizontal acceleration, m/s^2 (keeps tilt bounded on big errors).
    pub max_accel: f64,
    /// Largest commanded speed relative to the setpoint's, m/s (big position errors are
    /// flown at this speed instead of piling up velocity and overshooting).
    pub max_speed: f64,
    /// Linear aerodynamic drag, N per m/s of velocity relative to the air: the wind's push
    /// is drag / mass * (wind - v).
    pub drag: f64,
}

/// The wind at a drone: a mean air velocity and one sinusoidal gust per horizontal axis
/// (ENU, m/s), held over each integration step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wind {
    pub mean: [f64; 2],
    pub gust: [f64; 2],
    pub freq_hz: [f64; 2],
    pub phase: [f64; 2],
}

impl Wind {
    /// Air velocity at time t, m/s.
    pub fn at(&self, t: f64) -> [f64; 3] {
        let tau = std::f64::consts::TAU;
        [
            self.mean[0] + self.gust[0] * (tau * self.freq_hz[0] * t + self.phase[0]).sin(),
            self.mean[1] + self.gust[1] * (tau * self.freq_hz[1] * t + self.phase[1]).sin(),
            0.0,
        ]
    }

    /// The 8 words of the shader's `wind` buffer.
    pub fn words(&self) -> [f32; 8] {
        let w = [self.mean, self.gust, self.freq_hz, self.phase];
        [w[0][0], w[0][1], w[1][0], w[1][1], w[2][0], w[2][1], w[3][0], w[3][1]].map(|x| x as f32)
    }
}

impl Default for Airframe {
    fn default() -> Self {
        Airframe {
            mass: 1.5,
            arm: 0.25,
            inertia: [0.029, 0.029, 0.055],
            thrust_coeff: 8.5e-6,
            torque_coeff: 1.4e-7,
            min_thrust: 0.0,
            max_thrust: 8.0,
            motor_tau: 0.0,
            kp: [6.0, 6.0, 8.0],
            kv: [4.0, 4.0, 5.0],
            kr: [3.5, 3.5, 0.8],
            kw: [0.45, 0.45, 0.2],
            max_accel: 6.0,
            max_speed: 6.0,
            drag: 0.3,
        }
    }
}

impl Airframe {
    /// Reads a TOML airframe (absent keys keep the default), validated.
    pub fn load(path: &std::path::Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let a: Airframe = toml::from_str(&text).map_err(|e| Error::format(path, format!("not an airframe: {e}")))?;
        a.validate().map_err(|e| Error::format(path, e.to_string()))?;
        Ok(a)
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::invalid("airframe", m));
        let all = [
            self.mass,
            self.arm,
            self.thrust_coeff,
            self.torque_coeff,
            self.min_thrust,
            self.max_thrust,
            self.motor_tau,
            self.max_accel,
            self.max_speed,
            self.drag,
        ];
        if all
            .iter()
            .chain(&self.inertia)
            .chain(&self.kp)
            .chain(&self.kv)
            .chain(&self.kr)
            .chain(&self.kw)
            .any(|v| !v.is_finite())
        {
            return bad("every parameter must be a finite number".into());
        }
        if self.mass <= 0.0 {
            return bad(format!("mass {} must be positive", self.mass));
        }
        if self.arm <= 0.0 || self.thrust_coeff <= 0.0 || self.torque_coeff < 0.0 {
            return bad("arm and thrust_coeff must be positive, torque_coeff non-negative".into());
        }
        if self.inertia.iter().any(|&j| j <= 0.0) {
            return bad(format!("inertia {:?} is singular or not positive definite", self.inertia));
        }
        let [a, b, c] = self.inertia;
        if a + b < c || a + c < b || b + c < a {
            return bad(format!("inertia {:?} violates the triangle inequality of a rigid body", self.inertia));
        }
        if !(self.min_thrust >= 0.0 && self.max_thrust > self.min_thrust) {
            return bad(format!("thrust limits [{}, {}] are not 0 <= min < max", self.min_thrust, self.max_thrust));
        }
        if 4.0 * self.max_thrust <= self.mass * GRAVITY {
            return bad(format!("4 x {} N of thrust cannot lift {} kg", self.max_thrust, self.mass));
        }
        if self.motor_tau < 0.0 || self.max_accel <= 0.0 || self.max_speed <= 0.0 || self.drag < 0.0 {
            return bad("motor_tau and drag must be >= 0, max_accel and max_speed > 0".into());
        }
        if self.kv.iter().any(|&k| k <= 0.0) {
            return bad(format!("velocity gains {:?} must be positive", self.kv));
        }
        Ok(())
    }

    /// The largest integration step this airframe's controller stays stable at, s. The
    /// controller's commands are held over each step, so each loop is a sampled one: an
    /// attitude axis (angle and rate, gains kr and kw on inertia J, the torque held over h)
    /// has the characteristic polynomial z^2 - (2 - bh - ah^2/2) z + (1 - bh + ah^2/2) with
    /// a = kr/J, b = kw/J, whose roots lie in the unit circle (Jury) iff h < 2/b and
    /// h < 2b/a; the position loop (kp, kv) is the same form. RK4 on the motors' lag keeps
    /// stable for h < 2.78 tau. Half the smallest of these bounds is returned (the loops
    /// are coupled and saturate; half the margin keeps them well damped). 0 when a loop
    /// has no damping at all.
    pub fn max_stable_dt(&self) -> f64 {
        let mut h = f64::INFINITY;
        let mut pair = |a: f64, b: f64| {
            if b <= 0.0 {
                h = 0.0;
                return;
            }
            h = h.min(2.0 / b);
            if a > 0.0 {
                h = h.min(2.0 * b / a);
            }
        };
        for i in 0..3 {
            pair(self.kr[i] / self.inertia[i], self.kw[i] / self.inertia[i]);
            pair(self.kp[i], self.kv[i]);
        }
        if self.motor_tau > 0.0 {
            h = h.min(2.78 * self.motor_tau);
        }
        0.5 * h
    }

    /// Allocation: [T, tau_x, tau_y, tau_z] = A f for motor thrusts f. Motors at 45, 135,
    /// 225, 315 degrees, spinning +, -, +, - (yaw torque sign).
    pub fn allocation(&self) -> [[f64; 4]; 4] {
        let d = self.arm * std::f64::consts::FRAC_1_SQRT_2;
        let c = self.torque_coeff / self.thrust_coeff;
        [[1.0, 1.0, 1.0, 1.0], [d, d, -d, -d], [-d, d, d, -d], [c, -c, c, -c]]
    }

    /// Inverse allocation (closed form of the matrix above).
    pub fn motor_thrusts(&self, t: f64, tau: [f64; 3]) -> [f64; 4] {
        let d = self.arm * std::f64::consts::FRAC_1_SQRT_2;
        let c = self.torque_coeff / self.thrust_coeff;
        let (a, bx, by, bz) =
            (t / 4.0, tau[0] / (4.0 * d), tau[1] / (4.0 * d), if c > 0.0 { tau[2] / (4.0 * c) } else { 0.0 });
        [a + bx - by + bz, a + bx + by - bz, a - bx + by + bz, a - bx - by - bz]
    }
}

/// A flown state is lost beyond this distance from its setpoint, m.
pub const LOST_TRACKING_M: f64 = 100.0;
/// ... or beyond this roll or pitch, rad (the controller never commands more than
/// atan(max_accel / g); past 1.5 rad the drone is falling or tumbling).
pub const LOST_TILT_RAD: f64 = 1.5;

/// Why a flown state shows a diverged simulation (a non-finite value, a tumble, or a
/// tracking error past [`LOST_TRACKING_M`] from `setpoint`, when given), or None.
pub fn divergence(s: &State, setpoint: Option<[f64; 3]>) -> Option<String> {
    if !s.p.iter().chain(&s.v).chain(&s.euler).chain(&s.w).all(|x| x.is_finite()) {
        return Some("its state is not finite".into());
    }
    let tilt = s.euler[0].abs().max(s.euler[1].abs());
    if tilt > LOST_TILT_RAD {
        return Some(format!("it tilted {tilt:.2} rad (past {LOST_TILT_RAD})"));
    }
    if let Some(q) = setpoint {
        let e = ((s.p[0] - q[0]).powi(2) + (s.p[1] - q[1]).powi(2) + (s.p[2] - q[2]).powi(2)).sqrt();
        if e > LOST_TRACKING_M {
            return Some(format!("it is {e:.0} m from its setpoint (past {LOST_TRACKING_M} m)"));
        }
    }
    None
}

/// p, v, Euler angles (phi, theta, psi), body rates, motor thrusts (used when motor_tau > 0).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct State {
    pub p: [f64; 3],
    pub v: [f64; 3],
    pub euler: [f64; 3],
    pub w: [f64; 3],
    pub motors: [f64; 4],
}

/// What the controller tracks at an instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Setpoint {
    pub p: [f64; 3],
    pub v: [f64; 3],
    pub a: [f64; 3],
    pub yaw: f64,
}

type M3 = [[f64; 3]; 3];

fn rot(e: [f64; 3]) -> M3 {
    let (sf, cf) = e[0].sin_cos();
    let (st, ct) = e[1].sin_cos();
    let (sp, cp) = e[2].sin_cos();
    [
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ]
}

fn mv(m: &M3, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// The geometric controller: desired force from position/velocity errors with the
/// feed-forward acceleration (the position term's speed bounded by max_speed, the horizontal
/// acceleration by max_accel), desired attitude from it and the yaw, attitude error on SO(3),
/// rate error, collective thrust and torques, then motor thrusts through the inverse
/// allocation, saturated.
pub fn control(af: &Airframe, s: &State, sp: &Setpoint) -> [f64; 4] {
    let m = af.mass;
    let ep = [0, 1, 2].map(|i| s.p[i] - sp.p[i]);
    // -kp ep - kv ev written as kv (v_cmd - v), with the position part of v_cmd bounded
    let mut dv = [0, 1, 2].map(|i| -af.kp[i] / af.kv[i] * ep[i]);
    let n = norm(dv);
    if n > af.max_speed {
        dv = dv.map(|x| x * af.max_speed / n);
    }
    let mut acc = [0, 1, 2].map(|i| af.kv[i] * (sp.v[i] + dv[i] - s.v[i]) + sp.a[i]);
    let h = acc[0].hypot(acc[1]);
    if h > af.max_accel {
        acc[0] *= af.max_accel / h;
        acc[1] *= af.max_accel / h;
    }
    acc[2] = acc[2].clamp(-0.8 * GRAVITY, af.max_accel);
    let f_des = [m * acc[0], m * acc[1], m * (acc[2] + GRAVITY)];
    let r = rot(s.euler);
    let b3 = [r[0][2], r[1][2], r[2][2]];
    let thrust = dot(f_des, b3).max(0.0);
    let b3d = {
        let n = norm(f_des).max(1e-9);
        f_des.map(|x| x / n)
    };
    let b1c = [sp.yaw.cos(), sp.yaw.sin(), 0.0];
    let b2d = {
        let c = cross(b3d, b1c);
        let n = norm(c).max(1e-9);
        c.map(|x| x / n)
    };
    let b1d = cross(b2d, b3d);
    let rd: M3 = [[b1d[0], b2d[0], b3d[0]], [b1d[1], b2d[1], b3d[1]], [b1d[2], b2d[2], b3d[2]]];
    // e_R = 1/2 vee(Rd^T R - R^T Rd)
    let mut rdt_r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            rdt_r[i][j] = (0..3).map(|k| rd[k][i] * r[k][j]).sum();
        }
    }
    let er = [0.5 * (rdt_r[2][1] - rdt_r[1][2]), 0.5 * (rdt_r[0][2] - rdt_r[2][0]), 0.5 * (rdt_r[1][0] - rdt_r[0][1])];
    let ew = s.w;
    let j = af.inertia;
    let jw = [j[0] * s.w[0], j[1] * s.w[1], j[2] * s.w[2]];
    let gyro = cross(s.w, jw);
    let tau = [0, 1, 2].map(|i| -af.kr[i] * er[i] - af.kw[i] * ew[i] + gyro[i]);
    af.motor_thrusts(thrust, tau).map(|f| f.clamp(af.min_thrust, af.max_thrust))
}

/// Time derivative of the state under motor commands `cmd` (thrusts, N) in still air.
pub fn derivative(af: &Airframe, s: &State, cmd: &[f64; 4]) -> State {
    derivative_in(af, s, cmd, [0.0; 3])
}

/// Time derivative of the state under motor commands `cmd` in air moving at `air` (m/s).
pub fn derivative_in(af: &Airframe, s: &State, cmd: &[f64; 4], air: [f64; 3]) -> State {
    let f = if af.motor_tau > 0.0 { s.motors } else { *cmd };
    let a = af.allocation();
    let out: [f64; 4] = [0, 1, 2, 3].map(|i| (0..4).map(|k| a[i][k] * f[k]).sum());
    let r = rot(s.euler);
    let fw = mv(&r, [0.0, 0.0, out[0]]);
    let k = af.drag / af.mass;
    let acc = [
        fw[0] / af.mass + k * (air[0] - s.v[0]),
        fw[1] / af.mass + k * (air[1] - s.v[1]),
        fw[2] / af.mass - GRAVITY + k * (air[2] - s.v[2]),
    ];
    let (sf, cf) = s.euler[0].sin_cos();
    let ct = s.euler[1].cos();
    let tt = s.euler[1].tan();
    let (p, q, rr) = (s.w[0], s.w[1], s.w[2]);
    let euler_dot = [p + sf * tt * q + cf * tt * rr, cf * q - sf * rr, (sf * q + cf * rr) / ct];
    let j = af.inertia;
    let jw = [j[0] * p, j[1] * q, j[2] * rr];
    let g = cross(s.w, jw);
    let w_dot = [(out[1] - g[0]) / j[0], (out[2] - g[1]) / j[1], (out[3] - g[2]) / j[2]];
    let motors =
        if af.motor_tau > 0.0 { [0, 1, 2, 3].map(|i| (cmd[i] - s.motors[i]) / af.motor_tau) } else { [0.0; 4] };
    State { p: s.v, v: acc, euler: euler_dot, w: w_dot, motors }
}

fn axpy(s: &State, k: &State, h: f64) -> State {
    let add3 = |a: [f64; 3], b: [f64; 3]| [a[0] + h * b[0], a[1] + h * b[1], a[2] + h * b[2]];
    State {
        p: add3(s.p, k.p),
        v: add3(s.v, k.v),
        euler: add3(s.euler, k.euler),
        w: add3(s.w, k.w),
        motors: [0, 1, 2, 3].map(|i| s.motors[i] + h * k.motors[i]),
    }
}

/// One RK4 step of `dt` with the commands held, in still air.
pub fn rk4(af: &Airframe, s: &State, cmd: &[f64; 4], dt: f64) -> State {
    rk4_in(af, s, cmd, dt, [0.0; 3])
}

/// One RK4 step of `dt` with the commands and the air velocity `air` held.
pub fn rk4_in(af: &Airframe, s: &State, cmd: &[f64; 4], dt: f64, air: [f64; 3]) -> State {
    let k1 = derivative_in(af, s, cmd, air);
    let k2 = derivative_in(af, &axpy(s, &k1, dt / 2.0), cmd, air);
    let k3 = derivative_in(af, &axpy(s, &k2, dt / 2.0), cmd, air);
    let k4 = derivative_in(af, &axpy(s, &k3, dt), cmd, air);
    let mut out = *s;
    let comb = |a: f64, b: f64, c: f64, d: f64| (a + 2.0 * b + 2.0 * c + d) / 6.0;
    for i in 0..3 {
        out.p[i] += dt * comb(k1.p[i], k2.p[i], k3.p[i], k4.p[i]);
        out.v[i] += dt * comb(k1.v[i], k2.v[i], k3.v[i], k4.v[i]);
        out.euler[i] += dt * comb(k1.euler[i], k2.euler[i], k3.euler[i], k4.euler[i]);
        out.w[i] += dt * comb(k1.w[i], k2.w[i], k3.w[i], k4.w[i]);
    }
    for i in 0..4 {
        out.motors[i] += dt * comb(k1.motors[i], k2.motors[i], k3.motors[i], k4.motors[i]);
    }
    out
}

/// Flies `setpoint(t)` from `s0` for `seconds` at step `dt` (the controller runs every step,
/// its commands held over the step); returns the states and commands every `log_every` steps.
pub fn fly(
    af: &Airframe,
    s0: State,
    seconds: f64,
    dt: f64,
    log_every: usize,
    setpoint: impl Fn(f64) -> Setpoint,
) -> Vec<(f64, State, [f64; 4])> {
    fly_in(af, s0, seconds, dt, log_every, setpoint, &Wind::default())
}

/// [`fly`] in `wind` (evaluated at each step's start and held over it, as the shader does).
pub fn fly_in(
    af: &Airframe,
    s0: State,
    seconds: f64,
    dt: f64,
    log_every: usize,
    setpoint: impl Fn(f64) -> Setpoint,
    wind: &Wind,
) -> Vec<(f64, State, [f64; 4])> {
    let steps = (seconds / dt).round() as usize;
    let mut s = s0;
    let mut log = Vec::with_capacity(steps / log_every.max(1) + 1);
    for k in 0..steps {
        let t = k as f64 * dt;
        let cmd = control(af, &s, &setpoint(t));
        if k % log_every.max(1) == 0 {
            log.push((t, s, cmd));
        }
        s = rk4_in(af, &s, &cmd, dt, wind.at(t));
    }
    log.push((steps as f64 * dt, s, control(af, &s, &setpoint(steps as f64 * dt))));
    log
}
