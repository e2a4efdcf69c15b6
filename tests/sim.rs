//! The quadrotor model and geometric controller (f64): hover, a 10 m step, a circle, motor
//! saturation, the allocation, RK4's order, and bad airframes refused.
mod common;

use diffippo_gpu::sim::{control, fly, rk4, Airframe, Setpoint, State, GRAVITY};

fn at(p: [f64; 3]) -> impl Fn(f64) -> Setpoint {
    move |_| Setpoint { p, ..Default::default() }
}

#[test]
fn hover_holds_position() {
    let af = Airframe::default();
    let s0 = State { p: [1.0, -2.0, 30.0], ..Default::default() };
    let log = fly(&af, s0, 20.0, 0.002, 500, at([1.0, -2.0, 30.0]));
    let last = log.last().unwrap().1;
    let drift = (0..3).map(|i| (last.p[i] - s0.p[i]).abs()).fold(0.0, f64::max);
    assert!(drift < 1e-6, "hover drifted {drift} m");
    let f = log.last().unwrap().2;
    for m in f {
        assert!((m - af.mass * GRAVITY / 4.0).abs() < 1e-6, "hover thrust per motor {m}");
    }
}

#[test]
fn a_ten_metre_step_settles() {
    // stated: within 0.1 m after 6 s, overshoot below 5 % (0.5 m), altitude within 0.3 m
    let af = Airframe::default();
    let s0 = State { p: [0.0, 0.0, 30.0], ..Default::default() };
    let log = fly(&af, s0, 10.0, 0.002, 5, at([10.0, 0.0, 30.0]));
    let max_x = log.iter().map(|(_, s, _)| s.p[0]).fold(f64::MIN, f64::max);
    let overshoot = max_x - 10.0;
    let settle = log.iter().rev().find(|(_, s, _)| (s.p[0] - 10.0).abs() > 0.1).map_or(0.0, |(t, ..)| *t);
    let alt = log.iter().map(|(_, s, _)| (s.p[2] - 30.0).abs()).fold(0.0, f64::max);
    eprintln!("step: overshoot {overshoot:.3} m, settled (0.1 m) at {settle:.2} s, altitude error {alt:.3} m");
    assert!(overshoot < 0.5, "overshoot {overshoot}");
    assert!(settle < 6.0, "settling time {settle}");
    assert!(alt < 0.3, "altitude excursion {alt}");
}

#[test]
fn a_circle_is_tracked() {
    // radius 5 m at 2 m/s with the feed-forward acceleration; stated: error below 0.1 m after 5 s
    let af = Airframe::default();
    let (r, w) = (5.0, 2.0 / 5.0);
    let sp = move |t: f64| Setpoint {
        p: [r * (w * t).cos(), r * (w * t).sin(), 20.0],
        v: [-r * w * (w * t).sin(), r * w * (w * t).cos(), 0.0],
        a: [-r * w * w * (w * t).cos(), -r * w * w * (w * t).sin(), 0.0],
        yaw: w * t + std::f64::consts::FRAC_PI_2,
    };
    let s0 = State {
        p: [5.0, 0.0, 20.0],
        v: [0.0, 2.0, 0.0],
        euler: [0.0, 0.0, std::f64::consts::FRAC_PI_2],
        ..Default::default()
    };
    let log = fly(&af, s0, 20.0, 0.002, 10, sp);
    let worst = log
        .iter()
        .filter(|(t, ..)| *t > 5.0)
        .map(|(t, s, _)| {
            let d = sp(*t);
            ((s.p[0] - d.p[0]).powi(2) + (s.p[1] - d.p[1]).powi(2) + (s.p[2] - d.p[2]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max);
    eprintln!("circle: worst tracking error after 5 s {worst:.4} m");
    assert!(worst < 0.1, "tracking error {worst}");
}

#[test]
fn saturated_motors_stay_at_their_limits() {
    let af = Airframe::default();
    let s = State { p: [0.0, 0.0, 0.0], ..Default::default() };
    // far below the setpoint: full climb
    let f = control(&af, &s, &Setpoint { p: [0.0, 0.0, 1000.0], ..Default::default() });
    let climb = af.mass * (GRAVITY + af.max_accel) / 4.0;
    assert!(f.iter().all(|&m| (m - climb).abs() < 1e-9), "a 1000 m climb asks the acceleration limit: {f:?}");
    // far above: motors at the floor
    let f = control(&af, &s, &Setpoint { p: [0.0, 0.0, -1000.0], ..Default::default() });
    assert!(f.iter().all(|&m| m >= af.min_thrust && m <= af.max_thrust), "{f:?}");
    // spinning fast: torques saturate but commands stay inside the limits
    let s = State { w: [40.0, -30.0, 20.0], ..Default::default() };
    let f = control(&af, &s, &Setpoint::default());
    assert!(f.iter().all(|&m| (af.min_thrust..=af.max_thrust).contains(&m)), "{f:?}");
    assert!(f.contains(&af.max_thrust) && f.contains(&af.min_thrust), "both limits reached: {f:?}");
    // flown while saturated, the commands never leave the limits
    let log = fly(&af, s, 2.0, 0.002, 1, |_| Setpoint::default());
    assert!(log.iter().all(|(_, _, f)| f.iter().all(|&m| (af.min_thrust..=af.max_thrust).contains(&m))));
    assert!(log.iter().any(|(_, _, f)| f.contains(&af.max_thrust)));
}

#[test]
fn allocation_inverts_and_rk4_is_fourth_order() {
    let af = Airframe::default();
    let a = af.allocation();
    let f = af.motor_thrusts(12.0, [0.3, -0.2, 0.05]);
    let back: Vec<f64> = (0..4).map(|i| (0..4).map(|k| a[i][k] * f[k]).sum()).collect();
    for (g, w) in back.iter().zip([12.0, 0.3, -0.2, 0.05]) {
        assert!((g - w).abs() < 1e-12, "{back:?}");
    }
    // an uncontrolled tumble: halving dt must shrink the error about 16x
    let s0 = State { p: [0.0; 3], v: [1.0, 0.0, 0.0], euler: [0.1, -0.2, 0.3], w: [0.5, 0.3, -0.4], motors: [0.0; 4] };
    let cmd = [3.7, 3.6, 3.8, 3.65];
    let run = |dt: f64| {
        let mut s = s0;
        for _ in 0..(0.5 / dt).round() as usize {
            s = rk4(&af, &s, &cmd, dt);
        }
        s
    };
    let fine = run(0.0005);
    let e = |s: State| (0..3).map(|i| (s.p[i] - fine.p[i]).abs() + (s.euler[i] - fine.euler[i]).abs()).sum::<f64>();
    let (e1, e2) = (e(run(0.01)), e(run(0.005)));
    eprintln!("rk4 errors {e1:e} {e2:e}, ratio {:.1}", e1 / e2);
    assert!(e1 / e2 > 12.0 && e1 / e2 < 20.0, "ratio {}", e1 / e2);
}

#[test]
fn bad_airframes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("mass = -1.0", "mass"),
        ("mass = 0.0", "mass"),
        ("inertia = [0.0, 0.03, 0.05]", "inertia"),
        ("inertia = [0.01, 0.01, 0.5]", "triangle"),
        ("max_thrust = 1.0", "cannot lift"),
        ("min_thrust = 5.0\nmax_thrust = 4.0", "thrust limits"),
        ("arm = nan", "finite"),
        ("wings = 2", "unknown field"),
    ];
    for (text, want) in cases {
        let p = dir.path().join("af.toml");
        std::fs::write(&p, text).unwrap();
        let e = Airframe::load(&p).unwrap_err().to_string();
        assert!(e.contains(want) && e.contains("af.toml"), "{text:?}: {e}");
    }
    let p = dir.path().join("ok.toml");
    std::fs::write(&p, "mass = 2.0\nmax_thrust = 10.0").unwrap();
    let a = Airframe::load(&p).unwrap();
    assert_eq!((a.mass, a.max_thrust, a.arm), (2.0, 10.0, Airframe::default().arm));
}

#[test]
fn gpu_flight_matches_the_f64_twin_over_20_s() {
    // 64 drones from random states to random setpoints (steps up to 10 m, yaw turns), 20 s at
    // 2 ms; stated tolerance: positions within 5 mm, attitudes within 2e-3 rad, all along
    use diffippo_gpu::sim::gpu::{unpack, GpuSim, STATE_LEN};
    use rand::{Rng, SeedableRng};
    let Some(engine) = common::engine() else { return };
    let ctx = &engine.ctx;
    let seed = std::env::var("DIFFIPPO_TEST_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
    });
    eprintln!("DIFFIPPO_TEST_SEED={seed}");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let af = Airframe { motor_tau: 0.02, ..Airframe::default() };
    let n = 64;
    let mut states = Vec::new();
    let mut sps = Vec::new();
    for _ in 0..n {
        let p = [rng.random_range(-50.0..50.0), rng.random_range(-50.0..50.0), rng.random_range(10.0..40.0)];
        let hover = af.mass * GRAVITY / 4.0;
        let yaw0: f64 = rng.random_range(-3.0..3.0);
        states.push(State {
            p,
            v: [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.0],
            euler: [rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), yaw0],
            motors: [hover; 4],
            ..Default::default()
        });
        sps.push(Setpoint {
            p: [
                p[0] + rng.random_range(-10.0..10.0),
                p[1] + rng.random_range(-10.0..10.0),
                p[2] + rng.random_range(-5.0..5.0),
            ],
            // yaw turns stay clear of 180 degrees, where the SO(3) error picks a turning
            // direction that rounding can flip (a real bifurcation, not a kernel error)
            yaw: yaw0 + rng.random_range(-2.5..2.5),
            ..Default::default()
        });
    }
    let (dt, sub, frames) = (0.002, 250, 40); // a frame every 0.5 s
    let sim = GpuSim::new(&engine, &af, &states, &sps, dt, sub).unwrap();
    let log = sim.run(ctx, frames, true).unwrap();
    assert_eq!(log.len(), frames);
    let mut worst_p = 0.0f64;
    let mut worst_e = 0.0f64;
    for d in 0..n {
        let sp = sps[d];
        let cpu = fly(&af, states[d], frames as f64 * sub as f64 * dt, dt, sub, move |_| sp);
        for f in 0..frames {
            let (g, _) = unpack(&log[f][d * STATE_LEN..(d + 1) * STATE_LEN]);
            let c = cpu[f + 1].1;
            for i in 0..3 {
                worst_p = worst_p.max((g.p[i] - c.p[i]).abs());
                worst_e = worst_e.max((g.euler[i] - c.euler[i]).abs());
            }
        }
    }
    eprintln!("GPU vs CPU over 20 s: worst position {worst_p:.2e} m, worst angle {worst_e:.2e} rad");
    // The worst of 64 drones is about 1e-4 rad on most draws; a drone that saturates its
    // motors through a big yaw turn amplifies f32 rounding (seed 1798185725898638076: a
    // 1.8 rad turn overshooting by 1 rad with 0.6 rad of roll reached 1.01e-3 rad), so the
    // bound on angles is 2e-3 rad.
    assert!(worst_p < 5e-3 && worst_e < 2e-3, "position {worst_p} m, angle {worst_e} rad");
}

#[test]
fn the_shipped_airframe_file_is_the_default() {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/airframe.toml");
    assert_eq!(Airframe::load(&p).unwrap(), Airframe::default());
}

#[test]
fn lifted_plans_are_flown_on_the_gpu_as_on_the_cpu() {
    // planar plans (grid px) lifted at 2 m/px to 30 m after a take-off; cruise 5 m/s, 2 m/s^2.
    // Stated: GPU within 1 cm of the f64 twin all along; the drone ends within 0.2 m of the
    // last waypoint. The reference keeps its speed through corners (one speed profile over
    // the whole path, take-off leg included), so sharp corners are cut: the square's corners
    // and the top of the climb dominate its tracking error, reported, not bounded here.
    use diffippo_gpu::sim::gpu::{start_state, unpack, GpuSim, STATE_LEN};
    use diffippo_gpu::sim::path::{lift, Lift, PathRef};
    use diffippo_gpu::trajectory::{Pose, Trajectory};
    let Some(engine) = common::engine() else { return };
    let ctx = &engine.ctx;
    let af = Airframe::default();
    let l = Lift { metres_per_px: 2.0, origin: [100.0, 200.0], altitude: 30.0 };
    let square = Trajectory {
        id: 0,
        poses: vec![
            Pose::new(10.0, 10.0, 0.0),
            Pose::new(40.0, 10.0, 0.0),
            Pose::new(40.0, 40.0, std::f64::consts::FRAC_PI_2),
            Pose::new(10.0, 40.0, std::f64::consts::PI),
        ],
    };
    let arc = Trajectory {
        id: 1,
        poses: (0..30)
            .map(|k| {
                let a = k as f64 * 0.1;
                Pose::new(60.0 + 20.0 * a.cos(), 60.0 + 20.0 * a.sin(), a + std::f64::consts::FRAC_PI_2)
            })
            .collect(),
    };
    let paths: Vec<PathRef> = [&square, &arc].iter().map(|t| PathRef::new(lift(t, &l), 5.0, 2.0)).collect();
    let v0 = paths[0].verts[1];
    assert_eq!((v0[0], v0[1], v0[2]), (120.0, 180.0, 30.0), "px -> metres, north up the image");
    assert_eq!(paths[0].verts[0][2], 0.0, "take-off from the ground");
    let (dt, sub) = (0.002, 250);
    let secs = paths.iter().map(|p| p.profile.duration()).fold(0.0, f64::max) + 5.0;
    let frames = (secs / (dt * sub as f64)).ceil() as usize;
    let sim = GpuSim::with_paths(&engine, &af, &paths, dt, sub).unwrap();
    let log = sim.run(ctx, frames, true).unwrap();
    for (d, p) in paths.iter().enumerate() {
        let cpu = fly(&af, start_state(&af, p), frames as f64 * sub as f64 * dt, dt, sub, |t| p.setpoint_at(t));
        let (mut worst_gc, mut worst_track) = (0.0f64, 0.0f64);
        for f in 0..frames {
            let (g, _) = unpack(&log[f][d * STATE_LEN..(d + 1) * STATE_LEN]);
            let c = cpu[f + 1].1;
            let t = cpu[f + 1].0;
            let sp = p.setpoint_at(t);
            for i in 0..3 {
                worst_gc = worst_gc.max((g.p[i] - c.p[i]).abs());
            }
            worst_track = worst_track
                .max(((c.p[0] - sp.p[0]).powi(2) + (c.p[1] - sp.p[1]).powi(2) + (c.p[2] - sp.p[2]).powi(2)).sqrt());
        }
        let end = cpu.last().unwrap().1.p;
        let goal = p.verts.last().unwrap();
        let miss = ((end[0] - goal[0]).powi(2) + (end[1] - goal[1]).powi(2) + (end[2] - goal[2]).powi(2)).sqrt();
        eprintln!(
            "path {d}: GPU vs CPU {worst_gc:.2e} m, tracking {worst_track:.3} m, end miss {miss:.3} m, {:.1} s",
            p.profile.duration()
        );
        assert!(worst_gc < 1e-2, "GPU vs CPU {worst_gc}");
        assert!(worst_track < 15.0, "tracking {worst_track}");
        assert!(miss < 0.2, "end {miss}");
    }
}

#[test]
fn simulate_flies_a_planned_csv() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let plan = dir.path().join("plan.csv");
    std::fs::write(
        &plan,
        "traj,t,x,y,theta\n0,0,10,10,0\n0,1,20,10,0\n0,2,30,12,0.2\n1,0,5,40,-1.57\n1,1,5,30,-1.57\n",
    )
    .unwrap();
    let out = dir.path().join("flown.csv");
    let bin = env!("CARGO_BIN_EXE_diffippo-gpu");
    let o = std::process::Command::new(bin)
        .args([
            "simulate",
            "--trajectories",
            plan.to_str().unwrap(),
            "--metres-per-px",
            "1.0",
            "--altitude",
            "10",
            "--out",
            out.to_str().unwrap(),
            "--json",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let per = j["per_drone"].as_array().unwrap();
    assert_eq!(per.len(), 2);
    for d in per {
        assert_eq!(d["completed"], true);
        let flown = d["path_length_flown_m"].as_f64().unwrap();
        let planned = d["path_length_planned_m"].as_f64().unwrap();
        assert!(flown > 0.8 * planned && flown < 1.5 * planned, "{d}");
    }
    // without --json: the per-drone summary the README promises
    let o = std::process::Command::new(bin)
        .args(["simulate", "--trajectories", plan.to_str().unwrap(), "--metres-per-px", "1.0", "--altitude", "10"])
        .args(["--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let plain = String::from_utf8_lossy(&o.stdout);
    assert!(
        plain.contains("| drone | flight time") && plain.lines().filter(|l| l.ends_with("| yes |")).count() == 2,
        "{plain}"
    );
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.starts_with("traj,time,x,y,z,vx,vy,vz,roll,pitch,yaw,f1,f2,f3,f4\n"));
    let last0 = text.lines().rfind(|l| l.starts_with("0,")).unwrap();
    let v: Vec<f64> = last0.split(',').map(|x| x.parse().unwrap()).collect();
    assert!(
        (v[2] - 30.0).abs() < 0.3 && (v[3] + 12.0).abs() < 0.3 && (v[4] - 10.0).abs() < 0.3,
        "ends at the last waypoint: {last0}"
    );
    // render draws the flown paths over the planned ones
    let belief = dir.path().join("b.npy");
    diffippo_gpu::belief::synthetic::gaussians(48, 48, 2, 1).save(&belief).unwrap();
    let render = |extra: &[&str], png: &std::path::Path| {
        let mut args = vec![
            "render",
            "--belief",
            belief.to_str().unwrap(),
            "--trajectories",
            plan.to_str().unwrap(),
            "--out",
            png.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let o = std::process::Command::new(bin).args(&args).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        image::open(png).unwrap().to_rgb8()
    };
    let plain = render(&[], &dir.path().join("plain.png"));
    let with = render(&["--flown", out.to_str().unwrap(), "--metres-per-px", "1.0"], &dir.path().join("flown.png"));
    let changed = plain.pixels().zip(with.pixels()).filter(|(a, b)| a != b).count();
    assert!(changed > 20, "flown paths drawn ({changed} pixels changed)");
    let o = std::process::Command::new(bin)
        .args([
            "render",
            "--belief",
            belief.to_str().unwrap(),
            "--trajectories",
            plan.to_str().unwrap(),
            "--flown",
            out.to_str().unwrap(),
            "--out",
            dir.path().join("x.png").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "--flown without --metres-per-px is refused");
    // eval scores what was flown as it scores the plan: close to the plan's detection
    let score = |what: &[&str]| -> f64 {
        let o = std::process::Command::new(bin)
            .args(["eval", "--belief", belief.to_str().unwrap(), "--cpu", "--json"])
            .args(what)
            .output()
            .unwrap();
        assert!(o.status.success(), "{what:?}: {}", String::from_utf8_lossy(&o.stderr));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        j["union"]["p_det"].as_f64().unwrap()
    };
    let planned = score(&["--trajectories", plan.to_str().unwrap()]);
    let flown = score(&["--flown", out.to_str().unwrap(), "--metres-per-px", "1.0"]);
    assert!(planned > 0.0 && flown > 0.5 * planned && flown < 2.0 * planned + 0.05, "planned {planned}, flown {flown}");
    let o = std::process::Command::new(bin)
        .args(["eval", "--belief", belief.to_str().unwrap(), "--cpu", "--flown", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "eval --flown without a scale is refused");
    // bad flags: exit 2, nothing written
    let out2 = dir.path().join("bad.csv");
    let o = std::process::Command::new(bin)
        .args([
            "simulate",
            "--trajectories",
            plan.to_str().unwrap(),
            "--metres-per-px",
            "0",
            "--out",
            out2.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--metres-per-px"));
    assert!(!out2.exists());
}

/// A frame longer than llvmpipe lets one invocation loop (65535 iterations) is cut into
/// several dispatches: one frame of 70000 steps ends where ten frames of 7000 do.
#[test]
fn long_frames_are_split_into_dispatches() {
    use diffippo_gpu::sim::gpu::{dispatch_chunks, unpack, GpuSim, MAX_STEPS_PER_DISPATCH};
    assert_eq!(dispatch_chunks(10), vec![10]);
    let c = dispatch_chunks(70_000);
    assert_eq!(c.iter().sum::<usize>(), 70_000);
    assert!(c.iter().all(|&s| s <= MAX_STEPS_PER_DISPATCH) && c.len() == 5);
    let Some(engine) = common::engine() else { return };
    let ctx = &engine.ctx;
    let af = Airframe::default();
    let s0 = State { p: [0.0, 0.0, 10.0], ..Default::default() };
    // a drone that keeps flying: a far setpoint, reached at max_speed long after 140 s
    let sp = Setpoint { p: [900.0, -400.0, 30.0], yaw: 0.5, ..Default::default() };
    let long = GpuSim::new(&engine, &af, &[s0], &[sp], 0.002, 70_000).unwrap().run(ctx, 1, false).unwrap();
    let short = GpuSim::new(&engine, &af, &[s0], &[sp], 0.002, 7_000).unwrap().run(ctx, 10, false).unwrap();
    let (a, _) = unpack(&long[0]);
    let (b, _) = unpack(&short[0]);
    let moved = (a.p[0] - s0.p[0]).hypot(a.p[1] - s0.p[1]);
    assert!(moved > 300.0, "the drone should have flown far in 140 s, moved {moved} m");
    for i in 0..3 {
        assert!((a.p[i] - b.p[i]).abs() < 1e-3, "position {i}: {} vs {}", a.p[i], b.p[i]);
    }
}

#[test]
fn wind_pushes_as_the_f64_twin_says_and_the_controller_holds_against_it() {
    // 16 drones holding a point in seeded winds (mean up to 6 m/s, gusts up to 3 m/s at
    // 0.05-0.5 Hz), 30 s at 5 ms. Stated: GPU within 5 mm of the twin all along; in a steady
    // 5 m/s east wind the position loop settles downwind by drag w / (kp m) = 0.3 * 5 / 9 =
    // 0.167 m (no integral term), and not sideways.
    use diffippo_gpu::sim::gpu::{unpack, GpuSim, STATE_LEN};
    use diffippo_gpu::sim::{fly_in, Wind};
    use rand::{Rng, SeedableRng};
    let Some(engine) = common::engine() else { return };
    let ctx = &engine.ctx;
    let af = Airframe::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let hover = af.mass * GRAVITY / 4.0;
    let n = 16;
    let mut winds: Vec<Wind> = (0..n)
        .map(|_| Wind {
            mean: [rng.random_range(-6.0..6.0), rng.random_range(-6.0..6.0)],
            gust: [rng.random_range(0.0..3.0), rng.random_range(0.0..3.0)],
            freq_hz: [rng.random_range(0.05..0.5), rng.random_range(0.05..0.5)],
            phase: [rng.random_range(0.0..6.0), rng.random_range(0.0..6.0)],
        })
        .collect();
    winds[0] = Wind { mean: [5.0, 0.0], ..Wind::default() };
    let states: Vec<State> =
        (0..n).map(|d| State { p: [d as f64 * 10.0, 0.0, 30.0], motors: [hover; 4], ..Default::default() }).collect();
    let sps: Vec<Setpoint> = states.iter().map(|s| Setpoint { p: s.p, ..Default::default() }).collect();
    let (dt, sub, frames) = (0.005, 100, 60);
    let sim = GpuSim::new_in(&engine, &af, &states, &sps, &winds, dt, sub).unwrap();
    let log = sim.run(ctx, frames, true).unwrap();
    let mut worst = 0.0f64;
    for d in 0..n {
        let sp = sps[d];
        let cpu = fly_in(&af, states[d], frames as f64 * sub as f64 * dt, dt, sub, move |_| sp, &winds[d]);
        for f in 0..frames {
            let (g, _) = unpack(&log[f][d * STATE_LEN..(d + 1) * STATE_LEN]);
            for i in 0..3 {
                worst = worst.max((g.p[i] - cpu[f + 1].1.p[i]).abs());
            }
        }
    }
    assert!(worst < 5e-3, "GPU vs CPU in wind: {worst} m");
    let (g, _) = unpack(&log[frames - 1][..STATE_LEN]);
    let off = [g.p[0] - sps[0].p[0], g.p[1] - sps[0].p[1]];
    assert!((off[0] - 0.3 * 5.0 / (6.0 * 1.5)).abs() < 0.02 && off[1].abs() < 0.01, "steady offset {off:?}");
}

/// Issue 28: the step the sampled controller stays stable at. At the bound a 10 m step with
/// a yaw turn settles (within 0.1 m after 12 s, tilt never past 0.6 rad); at 3 times it
/// (past the attitude loop's Jury bound, twice the bound, where a limit cycle starts) the
/// same flight is lost, as `divergence` says.
#[test]
fn the_stable_step_bound_separates_settling_from_diverging_flights() {
    use diffippo_gpu::sim::divergence;
    for af in [Airframe::default(), Airframe { motor_tau: 0.02, ..Airframe::default() }] {
        let h = af.max_stable_dt();
        assert!(h > 0.01 && h < 0.2, "{h}");
        let sp = Setpoint { p: [10.0, 0.0, 30.0], yaw: 1.0, ..Default::default() };
        let s0 = State { p: [0.0, 0.0, 30.0], motors: [af.mass * GRAVITY / 4.0; 4], ..Default::default() };
        let log = fly(&af, s0, 12.0, h, 1, move |_| sp);
        let tilt = log.iter().map(|(_, s, _)| s.euler[0].abs().max(s.euler[1].abs())).fold(0.0, f64::max);
        let last = log.last().unwrap().1;
        let err = (0..3).map(|i| (last.p[i] - sp.p[i]).abs()).fold(0.0, f64::max);
        assert!(err < 0.1 && tilt < 0.6, "dt {h}: error {err} m, tilt {tilt} rad");
        assert!(log.iter().all(|(_, s, _)| divergence(s, Some(sp.p)).is_none()));
        let bad = fly(&af, s0, 12.0, 3.0 * h, 1, move |_| sp);
        assert!(
            bad.iter().any(|(_, s, _)| divergence(s, Some(sp.p)).is_some()),
            "dt {} should be lost: {:?}",
            3.0 * h,
            bad.last().unwrap().1
        );
    }
    let undamped = Airframe { kw: [0.0, 0.45, 0.2], ..Airframe::default() };
    assert_eq!(undamped.max_stable_dt(), 0.0);
    let lost = State { euler: [0.0, 1.6, 0.0], ..Default::default() };
    assert!(divergence(&lost, None).unwrap().contains("tilted"));
    let nan = State { v: [f64::NAN, 0.0, 0.0], ..Default::default() };
    assert!(divergence(&nan, None).unwrap().contains("not finite"));
    let far = State { p: [0.0, 0.0, -101.0], ..Default::default() };
    assert!(divergence(&far, Some([0.0; 3])).unwrap().contains("101 m"));
    assert!(divergence(&far, None).is_none());
}

/// Issue 28 points 1 and 2: `simulate` on hostile input. Off-map poses, a huge scale, a
/// crawl of a speed and a tiny step are refused before anything flies (exit 2, the flag
/// named, no file); a step the controller cannot keep stable is refused naming --dt; a drone
/// that cannot keep up is reported lost (exit 2, no log); a huge --max-time ends when every
/// drone has held its end for 5 s; a log longer than one read-back chunk (600 frames) runs
/// on without a gap, every drone at every logged instant in time order.
#[test]
fn simulate_bounds_its_flights_and_reports_lost_drones() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    std::fs::write(
        p("ok.csv"),
        "traj,t,x,y,theta\n0,0,10,10,0\n0,1,40,10,0\n0,2,40,40,1e30\n1,0,20,20,0\n1,1,60,20,0\n",
    )
    .unwrap();
    std::fs::write(p("off.csv"), "traj,t,x,y,theta\n0,0,1e6,-1e6,0\n0,1,1e7,5,0\n").unwrap();
    std::fs::write(p("long.csv"), "traj,t,x,y,theta\n0,0,0,0,0\n0,1,400,0,0\n").unwrap();
    std::fs::write(p("slow.toml"), "max_accel = 0.05\n").unwrap();
    let bin = env!("CARGO_BIN_EXE_diffippo-gpu");
    let sim = |args: &[&str], out: &str| {
        let o = std::process::Command::new(bin)
            .arg("simulate")
            .args(args)
            .args(["--out", &p(out), "--json"])
            .output()
            .unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).to_string(),
            String::from_utf8_lossy(&o.stdout).to_string(),
        )
    };
    let refused: [(&[&str], &str); 6] = [
        (&["--trajectories", &p("off.csv"), "--metres-per-px", "2"], "--trajectories"),
        (&["--trajectories", &p("ok.csv"), "--metres-per-px", "1e300"], "--trajectories"),
        (&["--trajectories", &p("ok.csv"), "--metres-per-px", "2", "--speed", "0.001"], "--dt"),
        (&["--trajectories", &p("ok.csv"), "--metres-per-px", "2", "--dt", "1e-9"], "steps a drone"),
        (&["--trajectories", &p("ok.csv"), "--metres-per-px", "2", "--dt", "0.5"], "stays stable"),
        (
            &[
                "--trajectories",
                &p("long.csv"),
                "--metres-per-px",
                "2",
                "--speed",
                "20",
                "--accel",
                "5",
                "--airframe",
                &p("slow.toml"),
            ],
            "was lost",
        ),
    ];
    for (i, (args, says)) in refused.iter().enumerate() {
        let out = format!("bad{i}.csv");
        let (code, err, _) = sim(args, &out);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(!dir.path().join(&out).exists(), "{args:?} left a log");
        assert!(std::fs::read_dir(dir.path()).unwrap().all(|e| !e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with(".tmp")));
    }
    let (code, err, json) =
        sim(&["--trajectories", &p("long.csv"), "--metres-per-px", "2", "--max-time", "1e12"], "f.csv");
    assert_eq!(code, Some(0), "{err}");
    let j: serde_json::Value = serde_json::from_str(&json).unwrap();
    let longest =
        j["per_drone"].as_array().unwrap().iter().map(|d| d["flight_time_s"].as_f64().unwrap()).fold(0.0, f64::max);
    let simulated = j["simulated_s"].as_f64().unwrap();
    assert!(simulated >= longest + 5.0 && simulated < longest + 5.2, "{simulated} vs {longest}");
    assert!(simulated / 0.1 > 600.0, "the log must cross a read-back chunk");
    let text = std::fs::read_to_string(p("f.csv")).unwrap();
    let rows: Vec<(u32, f64)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let mut f = l.split(',');
            (f.next().unwrap().parse().unwrap(), f.next().unwrap().parse().unwrap())
        })
        .collect();
    assert_eq!(rows.len(), (simulated / 0.1).round() as usize);
    for (k, r) in rows.iter().enumerate() {
        assert!(r.0 == 0 && (r.1 - (k + 1) as f64 * 0.1).abs() < 1e-6, "row {k}: {r:?}");
    }
    let (code, err, _) = sim(&["--trajectories", &p("ok.csv"), "--metres-per-px", "2"], "two.csv");
    assert_eq!(code, Some(0), "{err}");
    let text = std::fs::read_to_string(p("two.csv")).unwrap();
    let ids: Vec<&str> = text.lines().skip(1).take(6).map(|l| &l[..2]).collect();
    assert_eq!(ids, ["0,", "1,", "0,", "1,", "0,", "1,"], "every drone at each instant");
}
