//! Coverage-gradient refinement of classical plans, its local objective and gradient, the
//! total budget, and the length fit after resampling.

use diffippo_gpu::dataset::{generate, Kind};
use diffippo_gpu::planner::refine::{path_gradient, refine, Refine};
use diffippo_gpu::planner::{
    fit_length, path_length, plan_team_with, random_starts, resample_spacing, set_headings, TeamOpts, Tigris,
    TigrisParams,
};
use diffippo_gpu::reference::visibility::{self as twin, objective_grad, LocalScratch};
use diffippo_gpu::sensor::Sensor;
use diffippo_gpu::trajectory::Pose;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod common;
use common::assert_close;

/// A seeded random walk of `n` poses, ~5 px steps, inside an `s` x `s` map.
fn walk(n: usize, s: f64, seed: u64) -> Vec<Pose> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut p = Pose::new(rng.random_range(10.0..s - 10.0), rng.random_range(10.0..s - 10.0), 0.0);
    let mut out = vec![p];
    let mut dir: f64 = rng.random_range(-3.0..3.0);
    for _ in 1..n {
        dir += rng.random_range(-0.6..0.6);
        p = Pose::new((p.x + 5.0 * dir.cos()).clamp(1.0, s - 2.0), (p.y + 5.0 * dir.sin()).clamp(1.0, s - 2.0), 0.0);
        out.push(p);
    }
    set_headings(&mut out, 0.3);
    out
}

fn weights(b: &diffippo_gpu::map::BeliefMap) -> Vec<f64> {
    b.weights().into_iter().map(f64::from).collect()
}

#[test]
fn local_objective_and_gradient_match_the_twin() {
    for seed in [1u64, 2] {
        let (belief, _) = generate(Kind::Mixed, 72, seed + 10);
        let poses = walk(25, 72.0, seed);
        let s = Sensor::default();
        let (j, g) = objective_grad(&weights(&belief), 72, 72, &poses, &s, &mut LocalScratch::default());
        let trajs = [poses.clone()];
        let fwd = twin::forward(&belief, &trajs, &s);
        let gt = twin::gradient(&belief, &trajs, &s, &fwd);
        assert_close("J", &[j], &[fwd.objective()], 1e-12, 1e-9);
        assert!(j > 1e-3, "the walk sees some belief: J = {j}");
        let flat = |v: &[[f64; 3]]| v.iter().flatten().copied().collect::<Vec<f64>>();
        assert_close("dJ/dpose", &flat(&g), &flat(&gt), 1e-12, 1e-8);
    }
}

#[test]
fn path_gradient_matches_finite_differences_of_headings_along_the_path() {
    let (belief, _) = generate(Kind::Blobs, 64, 3);
    let b = weights(&belief);
    let s = Sensor::default();
    let poses = walk(12, 64.0, 7);
    let j_of = |p: &[Pose]| {
        let mut q = p.to_vec();
        set_headings(&mut q, 0.3);
        objective_grad(&b, 64, 64, &q, &s, &mut LocalScratch::default()).0
    };
    let (_, g3) = objective_grad(&b, 64, 64, &poses, &s, &mut LocalScratch::default());
    let g = path_gradient(&poses, &g3);
    let h = 1e-5;
    let (mut got, mut want) = (Vec::new(), Vec::new());
    for (i, gi) in g.iter().enumerate() {
        for (c, gc) in gi.iter().enumerate() {
            let mut a = poses.clone();
            let mut z = poses.clone();
            if c == 0 {
                a[i].x += h;
                z[i].x -= h;
            } else {
                a[i].y += h;
                z[i].y -= h;
            }
            want.push((j_of(&a) - j_of(&z)) / (2.0 * h));
            got.push(*gc);
        }
    }
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(scale > 1e-5, "the objective moves with the poses: {scale}");
    assert_close("dJ/d(x, y) with headings along the path", &got, &want, 1e-4 * scale, 1e-3);
}

#[test]
fn refinement_raises_detection_and_keeps_start_length_and_map() {
    let (belief, _) = generate(Kind::Mixed, 96, 21);
    let b = weights(&belief);
    let s = Sensor::default();
    // a straight line through the map
    let mut line: Vec<Pose> = (0..40).map(|i| Pose::new(12.0 + 1.8 * i as f64, 20.0 + 1.3 * i as f64, 0.0)).collect();
    set_headings(&mut line, 0.6);
    let before = objective_grad(&b, 96, 96, &line, &s, &mut LocalScratch::default()).0;
    for free_heading in [false, true] {
        let r = Refine { iterations: 25, step: 1.0, free_heading };
        let out = refine(&line, &b, 96, 96, &s, &r);
        assert_eq!(out, refine(&line, &b, 96, 96, &s, &r), "deterministic");
        assert_eq!(out.len(), line.len());
        assert_eq!(out[0], line[0], "the start stays");
        let after = objective_grad(&b, 96, 96, &out, &s, &mut LocalScratch::default()).0;
        assert!(after > before * 1.05, "free_heading {free_heading}: J {before} -> {after}");
        assert!(path_length(&out) <= path_length(&line) + 1e-9, "no longer than before");
        assert!(path_length(&out) > 0.95 * path_length(&line), "{} vs {}", path_length(&out), path_length(&line));
        for q in &out {
            assert!(q.x >= 0.0 && q.y >= 0.0 && q.x <= 95.0 && q.y <= 95.0, "{q:?}");
            assert!(q.theta.abs() <= std::f64::consts::PI, "headings in (-pi, pi]: {q:?}");
        }
        if !free_heading {
            let mut h = out.clone();
            set_headings(&mut h, line[0].theta);
            for (a, z) in out.iter().zip(&h).skip(1) {
                assert!((a.theta - z.theta).abs() < 1e-12, "headings follow the path");
            }
        }
    }
    // switched off: the path itself
    assert_eq!(refine(&line, &b, 96, 96, &s, &Refine::default()), line);
}

#[test]
fn fit_length_reaches_the_cap_after_resampling_and_never_exceeds_it() {
    // a wiggly path: resampling at 6 px cuts its corners
    let mut wig: Vec<Pose> =
        (0..400).map(|i| Pose::new(i as f64 * 1.5, 30.0 + 6.0 * (i as f64 * 0.5).sin(), 0.0)).collect();
    set_headings(&mut wig, 0.0);
    let full = path_length(&wig);
    assert!(path_length(&resample_spacing(&wig, 6.0)) < 0.97 * full, "the test path loses length when resampled");
    for cap in [300.0, 700.0] {
        let out = fit_length(&wig, cap, 6.0);
        let l = path_length(&out);
        assert!(l <= cap + 1e-9 && l >= 0.99 * cap, "cap {cap}: {l}");
        assert_eq!((out[0].x, out[0].y), (wig[0].x, wig[0].y), "starts at the start");
    }
    // a cap beyond the path: the resampled path as it is
    let long = fit_length(&wig, 10.0 * full, 6.0);
    assert_eq!(long, resample_spacing(&wig, 6.0));
}

#[test]
fn total_budget_caps_every_agent_and_refinement_helps_the_team() {
    let (belief, _) = generate(Kind::Mixed, 96, 8);
    let starts = random_starts(96, 96, 2, 3);
    let tig = Tigris { params: TigrisParams { iterations: 150, replans: 3, ..TigrisParams::default() } };
    let s = Sensor::default();
    let plain = TeamOpts { total_budget: 220.0, ..TeamOpts::default() };
    let a = plan_team_with(&tig, &belief, &starts, 150.0, 6.0, s, 5, &plain).unwrap();
    for t in &a.trajectories {
        assert!(t.path_length() <= 220.0 + 1e-9 && t.path_length() > 150.0, "{}", t.path_length());
    }
    let refined = TeamOpts { refine: Refine { iterations: 15, step: 1.0, free_heading: false }, ..plain.clone() };
    let r = plan_team_with(&tig, &belief, &starts, 150.0, 6.0, s, 5, &refined).unwrap();
    let score = |t: &diffippo_gpu::trajectory::TrajectorySet| {
        let trajs: Vec<Vec<Pose>> = t.trajectories.iter().map(|x| x.poses.clone()).collect();
        twin::objective(&belief, &trajs, &s)
    };
    assert!(score(&r) > score(&a), "refined team {} vs {}", score(&r), score(&a));
    for (x, y) in r.trajectories.iter().zip(&a.trajectories) {
        assert!(x.path_length() <= y.path_length() + 1e-9);
    }
    assert!(
        plan_team_with(&tig, &belief, &starts, 150.0, 6.0, s, 5, &TeamOpts { total_budget: -1.0, ..plain }).is_err()
    );
}

#[test]
fn gpu_refinement_matches_the_twin_objective_and_raises_detection() {
    let Some(ctx) = common::gpu() else { return };
    let engine = std::sync::Arc::new(diffippo_gpu::gpu::Engine::from_context(ctx));
    let gpu = diffippo_gpu::planner::refine::GpuObjective::new(engine).unwrap();
    let (belief, _) = generate(Kind::Mixed, 80, 31);
    let b = weights(&belief);
    let s = Sensor::default();
    let mut line: Vec<Pose> = (0..30).map(|i| Pose::new(10.0 + 2.0 * i as f64, 15.0 + 1.5 * i as f64, 0.0)).collect();
    set_headings(&mut line, 0.6);
    let before = objective_grad(&b, 80, 80, &line, &s, &mut LocalScratch::default()).0;
    // zero steps: nothing moves; a few: J rises, and the GPU and twin runs agree closely
    let zero = diffippo_gpu::planner::refine::refine_gpu(&line, &b, 80, 80, &s, &Refine::default(), &gpu).unwrap();
    assert_eq!(zero, line);
    let r = Refine { iterations: 10, step: 1.0, free_heading: false };
    let g = diffippo_gpu::planner::refine::refine_gpu(&line, &b, 80, 80, &s, &r, &gpu).unwrap();
    assert_eq!(g, diffippo_gpu::planner::refine::refine_gpu(&line, &b, 80, 80, &s, &r, &gpu).unwrap(), "reproducible");
    let c = refine(&line, &b, 80, 80, &s, &r);
    let jg = objective_grad(&b, 80, 80, &g, &s, &mut LocalScratch::default()).0;
    let jc = objective_grad(&b, 80, 80, &c, &s, &mut LocalScratch::default()).0;
    assert!(jg > before * 1.02, "GPU refinement: J {before} -> {jg}");
    assert!((jg - jc).abs() < 0.02 * jc, "GPU {jg} vs twin {jc} after the same steps");
    assert_eq!(g[0], line[0]);
    assert!((path_length(&g) - path_length(&line)).abs() < 1e-6 * path_length(&line));
}

#[test]
fn plan_command_refines_on_the_gpu_or_the_twin_within_the_total_budget() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_diffippo-gpu");
    let (b, _) = generate(Kind::Mixed, 64, 6);
    let bp = dir.path().join("b.npy");
    b.save(&bp).unwrap();
    let mut got = Vec::new();
    for extra in [&[][..], &["--refine-cpu"][..]] {
        let out = dir.path().join(format!("t{}.csv", got.len()));
        let o = std::process::Command::new(bin)
            .args(["plan", "--planner", "greedy", "--belief", bp.to_str().unwrap(), "--out", out.to_str().unwrap()])
            .args(["--k", "2", "--budget", "200", "--total-budget", "120", "--refine", "5", "--seed", "2", "--json"])
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{extra:?}: {}", String::from_utf8_lossy(&o.stderr));
        let t = diffippo_gpu::trajectory::TrajectorySet::read_csv(&out).unwrap();
        for tr in &t.trajectories {
            assert!(tr.path_length() <= 120.0 + 1e-6, "{extra:?}: {}", tr.path_length());
        }
        got.push(t);
    }
    // the same steps from two gradients (f32 GPU, f64 twin): close, not necessarily equal
    for (g, c) in got[0].trajectories.iter().zip(&got[1].trajectories) {
        let d = g.poses.iter().zip(&c.poses).map(|(a, z)| (a.x - z.x).hypot(a.y - z.y)).fold(0.0, f64::max);
        assert!(d < 2.0, "GPU and twin refinements drift apart by {d} px");
    }
}
