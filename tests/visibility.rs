//! GPU visibility kernels against the f64 CPU twin, the twin's gradient against central
//! finite differences, and edge cases.

mod common;

use common::{assert_close, gpu};
use diffippo_gpu::gpu::GpuContext;
use diffippo_gpu::kernels::visibility::{VisOutput, VisRequest, VisibilityKernels, VisibilityPlan};
use diffippo_gpu::map::BeliefMap;
use diffippo_gpu::reference::visibility as twin;
use diffippo_gpu::sensor::Sensor;
use diffippo_gpu::trajectory::Pose;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn fresh_seed() -> u64 {
    // Fresh inputs every run; the seed is printed so a failure can be replayed.
    let s = std::env::var("DIFFIPPO_TEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
    });
    eprintln!("DIFFIPPO_TEST_SEED={s}");
    s
}

fn random_belief(rng: &mut ChaCha8Rng, h: usize, w: usize, removed: f64) -> BeliefMap {
    let data =
        (0..h * w).map(|_| if rng.random_bool(removed) { f32::NAN } else { rng.random_range(0.0f32..1.0) }).collect();
    BeliefMap { height: h, width: w, data }
}

/// Whether pose `p` is clear of the model's corners: its heading ray (ahead or behind) misses
/// every cell centre within `r` by more than 1e-4 rad, and no centre is within 0.3 px. On the
/// ray |dtheta| has a corner, so f32 and f64 may take different sides and finite
/// differences straddle it; such poses test rounding, not the kernels.
fn clear_of_cells(p: &Pose, h: usize, w: usize, r: f64) -> bool {
    let (i0, i1) = ((p.y - r).floor().max(0.0) as usize, ((p.y + r).ceil().max(0.0) as usize).min(h));
    let (j0, j1) = ((p.x - r).floor().max(0.0) as usize, ((p.x + r).ceil().max(0.0) as usize).min(w));
    (i0..i1).all(|i| {
        (j0..j1).all(|j| {
            let (dx, dy) = (j as f64 - p.x, i as f64 - p.y);
            let d = dx.hypot(dy);
            d > r || (d > 0.3 && (dy.atan2(dx) - p.theta).sin().abs() > 1e-4)
        })
    })
}

fn random_trajs(rng: &mut ChaCha8Rng, h: usize, w: usize, k: usize, t: usize, margin: f64) -> Vec<Vec<Pose>> {
    let r = Sensor::default().r_cut().max(50.0);
    (0..k)
        .map(|_| {
            (0..t)
                .map(|_| loop {
                    let p = Pose::new(
                        rng.random_range(-margin..w as f64 + margin),
                        rng.random_range(-margin..h as f64 + margin),
                        rng.random_range(-4.0..4.0),
                    );
                    if clear_of_cells(&p, h, w, r) {
                        break p;
                    }
                })
                .collect()
        })
        .collect()
}

struct Gpu {
    ctx: GpuContext,
    kernels: VisibilityKernels,
}

fn setup() -> Option<Gpu> {
    let ctx = gpu()?;
    let kernels = VisibilityKernels::new(&ctx).expect("kernels build");
    Some(Gpu { ctx, kernels })
}

/// Plans, uploads and runs the GPU with every output; returns the bands used and the output.
fn run_gpu(g: &Gpu, belief: &BeliefMap, trajs: &[Vec<Pose>], sensor: Sensor, limit: Option<u64>) -> (usize, VisOutput) {
    let lengths: Vec<usize> = trajs.iter().map(|t| t.len()).collect();
    let plan = VisibilityPlan::new(&g.ctx, &g.kernels, belief, &lengths, sensor, limit).expect("plan");
    let flat: Vec<Pose> = trajs.iter().flatten().copied().collect();
    plan.set_poses(&g.ctx, &flat).unwrap();
    let all = VisRequest { gradient: true, union_map: true, traj_maps: true };
    (plan.n_bands(), plan.execute(&g.ctx, &g.kernels, all).expect("execute"))
}

/// Runs the GPU with every output, compares with the twin. Returns the number of bands used.
fn compare(g: &Gpu, belief: &BeliefMap, trajs: &[Vec<Pose>], sensor: Sensor, limit: Option<u64>) -> usize {
    let (bands, out) = run_gpu(g, belief, trajs, sensor, limit);
    let f = twin::forward(belief, trajs, &sensor);
    let grad_ref = twin::gradient(belief, trajs, &sensor, &f);
    let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    assert_close("V_b maps", &f64s(&out.traj_maps), &f.traj_maps, 1e-4, 1e-4);
    assert_close("V_union map", &f64s(&out.union_map), &f.union_map(), 1e-4, 1e-4);
    let s = out.sums.unwrap();
    let mut got = vec![s.union_bv, s.union_v, s.belief];
    let mut want = vec![f.sums.union_bv, f.sums.union_v, f.sums.belief];
    for (a, b) in s.per_traj.iter().zip(&f.sums.per_traj) {
        got.extend([a.0, a.1]);
        want.extend([b.0, b.1]);
    }
    assert_close("sums", &got, &want, 1e-3, 1e-4);
    assert_close("J", &[s.objective()], &[f.objective()], 1e-5, 1e-4);
    // Gradients: rtol 1e-3, atol 1e-3 of the largest reference component (the raw values
    // scale with 1 / sum B, so an absolute 1e-3 would accept anything).
    let gref: Vec<f64> = grad_ref.iter().flatten().copied().collect();
    let ggot: Vec<f64> = out.grad.iter().flat_map(|g| g.iter().map(|&v| v as f64)).collect();
    let scale = gref.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(ggot.iter().all(|v| v.is_finite()), "non-finite gradient");
    assert_close("gradient", &ggot, &gref, 1e-3 * scale, 1e-3);
    bands
}

#[test]
fn gpu_matches_twin_on_random_inputs() {
    let Some(g) = setup() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(fresh_seed());
    for &(h, w, k, t) in &[(64usize, 80usize, 3usize, 20usize), (37, 53, 2, 9), (128, 128, 5, 40)] {
        let belief = random_belief(&mut rng, h, w, 0.1);
        let trajs = random_trajs(&mut rng, h, w, k, t, 10.0);
        compare(&g, &belief, &trajs, Sensor::default(), None);
    }
}

#[test]
fn every_kernel_variant_matches_twin() {
    // The adapter may offer subgroups; the portable kernels, the subgroup walk (vis_grad_sg)
    // and the tile-major gradient (vis_grad_tiles, 8-lane subgroups) must each stay correct,
    // unbanded and in bands.
    let Some(mut ctx) = gpu() else { return };
    let sg = ctx.device.features().contains(wgpu::Features::SUBGROUP);
    let eight = VisibilityKernels::eight_lanes(&ctx);
    let mut variants = vec![(false, false)];
    if sg {
        variants.push((true, false));
    }
    if eight {
        variants.push((true, true));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(fresh_seed());
    let belief = random_belief(&mut rng, 70, 45, 0.05);
    let trajs = random_trajs(&mut rng, 70, 45, 4, 17, 5.0);
    let lengths: Vec<usize> = trajs.iter().map(|t| t.len()).collect();
    for (subgroups, tiles) in variants {
        let kernels = VisibilityKernels::with_variants(&ctx, subgroups, tiles).unwrap();
        let plan = VisibilityPlan::new(&ctx, &kernels, &belief, &lengths, Sensor::default(), None).unwrap();
        assert_eq!(plan.tile_grad(), tiles, "variant ({subgroups}, {tiles})");
        let g = Gpu { ctx, kernels };
        compare(&g, &belief, &trajs, Sensor::default(), None);
        // 48 KiB: a few bands, with room for the tile kernel's partial sums
        let bands = compare(&g, &belief, &trajs, Sensor::default(), Some(48 * 1024));
        assert!(bands > 1, "variant ({subgroups}, {tiles}): {bands} band");
        ctx = g.ctx;
    }
    // the default kernels take the tile-major gradient wherever it can run
    let kernels = VisibilityKernels::new(&ctx).unwrap();
    let plan = VisibilityPlan::new(&ctx, &kernels, &belief, &lengths, Sensor::default(), None).unwrap();
    assert_eq!(plan.tile_grad(), eight);
    // and fall back to the walk where its partial sums do not fit: 6 tiles x 68 poses x 16
    // bytes of one tile row exceed 4 KiB
    let plan = VisibilityPlan::new(&ctx, &kernels, &belief, &lengths, Sensor::default(), Some(4 * 1024)).unwrap();
    assert!(!plan.tile_grad());
    assert!(plan.n_bands() > 1);
}

#[test]
fn twin_gradient_matches_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(fresh_seed());
    let belief = random_belief(&mut rng, 48, 40, 0.1);
    // Poses clear of the |dtheta| corner (see clear_of_cells) and well inside the map.
    let trajs: Vec<Vec<Pose>> = (0..3)
        .map(|_| {
            (0..6)
                .map(|_| loop {
                    let p = Pose::new(
                        rng.random_range(5.3..34.7),
                        rng.random_range(5.3..42.7),
                        rng.random_range(-3.0..3.0),
                    );
                    if clear_of_cells(&p, 48, 40, 100.0) {
                        break p;
                    }
                })
                .collect()
        })
        .collect();
    for sensor in [Sensor::default(), Sensor { r_max: 12.0, fov_deg: 90.0, k_r: 0.5, k_theta: 3.0 }] {
        let f = twin::forward(&belief, &trajs, &sensor);
        let g = twin::gradient(&belief, &trajs, &sensor, &f);
        // Five-point central differences with a small step: truncation O(h^4) keeps cells close
        // to a pose (sharp curvature) harmless, and the step stays well inside the kink of
        // |dtheta| that a cell exactly on the heading ray puts into the paper's model.
        let h = 2e-6;
        let mut fd = Vec::new();
        for b in 0..trajs.len() {
            for t in 0..trajs[b].len() {
                for c in 0..3 {
                    // The uncut objective is smooth; the cut one jumps by < 1e-8 where a cell
                    // crosses r_cut, which differences would amplify by 1 / h.
                    let j_at = |d: f64| {
                        let mut moved = trajs.clone();
                        let p = &mut moved[b][t];
                        match c {
                            0 => p.x += d,
                            1 => p.y += d,
                            _ => p.theta += d,
                        }
                        twin::objective_uncut(&belief, &moved, &sensor)
                    };
                    fd.push((j_at(-2.0 * h) - 8.0 * j_at(-h) + 8.0 * j_at(h) - j_at(2.0 * h)) / (12.0 * h));
                }
            }
        }
        let an: Vec<f64> = g.iter().flatten().copied().collect();
        let scale = fd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(scale > 1e-4, "gradient too small to test: {scale}");
        assert_close("twin gradient vs finite differences", &an, &fd, 1e-5 * scale, 1e-4);
    }
}

#[test]
fn range_cut_changes_j_by_less_than_1e6() {
    let mut rng = ChaCha8Rng::seed_from_u64(fresh_seed());
    let belief = random_belief(&mut rng, 96, 96, 0.0);
    let trajs = random_trajs(&mut rng, 96, 96, 2, 30, 0.0);
    let s = Sensor::default();
    let cut = twin::objective(&belief, &trajs, &s);
    let exact = twin::objective_uncut(&belief, &trajs, &s);
    assert!((cut - exact).abs() < 1e-6, "cut {cut} exact {exact}");
    assert!(exact > 0.05, "trajectories should see something: J = {exact}");
}

#[test]
fn edge_cases_match_twin() {
    let Some(g) = setup() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(fresh_seed());
    // K = 1, T = 1
    let belief = random_belief(&mut rng, 33, 29, 0.0);
    compare(&g, &belief, &[vec![Pose::new(14.0, 16.0, 0.3)]], Sensor::default(), None);
    // poses far outside the map (and one exactly on a cell centre)
    let trajs = vec![
        vec![Pose::new(-500.0, 12.0, 0.0), Pose::new(1e6, -1e6, 1.0), Pose::new(3.0, 3.0, 2.0)],
        vec![Pose::new(-30.0, -30.0, 0.78), Pose::new(60.0, 40.0, -2.0)],
    ];
    compare(&g, &belief, &trajs, Sensor::default(), None);
    // sizes that are not multiples of the tile, wide and tall
    for &(h, w) in &[(2usize, 3usize), (1, 300), (300, 1), (17, 9)] {
        let b = random_belief(&mut rng, h, w, 0.0);
        let t = random_trajs(&mut rng, h, w, 2, 5, 3.0);
        compare(&g, &b, &t, Sensor::default(), None);
    }
    // 360 degree field of view, sharp sensor
    let t = random_trajs(&mut rng, 33, 29, 3, 7, 0.0);
    compare(&g, &belief, &t, Sensor { r_max: 8.0, fov_deg: 360.0, k_r: 4.0, k_theta: 20.0 }, None);
}

#[test]
fn all_zero_belief_gives_zero_objective_and_no_nan() {
    let Some(g) = setup() else { return };
    let belief = BeliefMap { height: 40, width: 50, data: vec![0.0; 2000] };
    let trajs = vec![vec![Pose::new(20.0, 20.0, 0.0), Pose::new(25.0, 20.0, 0.0)]];
    let plan = VisibilityPlan::new(&g.ctx, &g.kernels, &belief, &[2], Sensor::default(), None).unwrap();
    plan.set_poses(&g.ctx, &trajs[0]).unwrap();
    let out =
        plan.execute(&g.ctx, &g.kernels, VisRequest { gradient: true, union_map: true, traj_maps: false }).unwrap();
    let s = out.sums.unwrap();
    assert_eq!(s.objective(), 0.0);
    assert!(s.union_v > 10.0, "visibility is geometric and must not vanish: {}", s.union_v);
    assert!(out.grad.iter().flatten().all(|v| *v == 0.0), "{:?}", out.grad);
    assert!(out.union_map.iter().all(|v| v.is_finite()));
    // the same through the twin
    let f = twin::forward(&belief, &trajs, &Sensor::default());
    assert_eq!(f.objective(), 0.0);
    assert!(twin::gradient(&belief, &trajs, &Sensor::default(), &f).iter().flatten().all(|v| *v == 0.0));
}

#[test]
fn banded_work_matches_unbanded_and_twin() {
    // A 16 KiB binding limit forces the 150 x 130 map with K = 3 into many row bands.
    let Some(g) = setup() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(fresh_seed());
    let belief = random_belief(&mut rng, 150, 130, 0.05);
    let trajs = random_trajs(&mut rng, 150, 130, 3, 25, 10.0);
    let bands = compare(&g, &belief, &trajs, Sensor::default(), Some(16 * 1024));
    assert!(bands >= 10, "expected many bands, got {bands}");
    assert_eq!(compare(&g, &belief, &trajs, Sensor::default(), None), 1);
}

#[test]
fn map_larger_than_one_binding_is_split() {
    // V_b of 9 trajectories over 2048 x 2048 cells is 151 MiB, above lavapipe's 128 MiB binding.
    let Some(g) = setup() else { return };
    let (h, w, k) = (2048usize, 2048usize, 9usize);
    let mut rng = ChaCha8Rng::seed_from_u64(fresh_seed());
    // smooth belief: a striped one makes the per-pose gradient a near-cancelling sum whose
    // f32 error is set by the cancellation, not by the kernels
    let belief = diffippo_gpu::belief::synthetic::gaussians(h, w, 8, rng.random());
    let trajs: Vec<Vec<Pose>> = (0..k)
        .map(|_| {
            (0..3)
                .map(|_| loop {
                    // f32 spacing near 2048 is 1.2e-4 px; give both sides the same pose,
                    // so that what is compared is the banded arithmetic, not input rounding
                    let f32_exact = |v: f64| (v * 64.0).round() / 64.0;
                    let p = Pose::new(
                        f32_exact(rng.random_range(0.0..2047.0)),
                        f32_exact(rng.random_range(0.0..2047.0)),
                        f32_exact(rng.random_range(-3.0..3.0)),
                    );
                    if clear_of_cells(&p, h, w, 50.0) {
                        break p;
                    }
                })
                .collect()
        })
        .collect();
    let lengths = vec![3; k];
    let plan = VisibilityPlan::new(&g.ctx, &g.kernels, &belief, &lengths, Sensor::default(), None).unwrap();
    let needed = (h * w * k * 4) as u64;
    if needed > g.ctx.max_binding() {
        assert!(plan.n_bands() > 1, "{needed} bytes must be split over bands");
    }
    plan.set_poses(&g.ctx, &trajs.iter().flatten().copied().collect::<Vec<_>>()).unwrap();
    let out = plan.execute(&g.ctx, &g.kernels, VisRequest { gradient: true, ..Default::default() }).unwrap();
    let f = twin::forward(&belief, &trajs, &Sensor::default());
    let s = out.sums.unwrap();
    assert_close("J (large map)", &[s.objective()], &[f.objective()], 1e-6, 1e-3);
    assert_close("sum V_union (large map)", &[s.union_v], &[f.sums.union_v], 1e-2, 1e-4);
    let gref: Vec<f64> = twin::gradient(&belief, &trajs, &Sensor::default(), &f).into_iter().flatten().collect();
    let scale = gref.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let ggot: Vec<f64> = out.grad.iter().flat_map(|g| g.iter().map(|&v| v as f64)).collect();
    assert_close("gradient (large map)", &ggot, &gref, 1e-3 * scale, 1e-3);
}

#[test]
fn same_inputs_give_identical_bits() {
    let Some(g) = setup() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let belief = random_belief(&mut rng, 64, 64, 0.1);
    let trajs = random_trajs(&mut rng, 64, 64, 3, 20, 0.0);
    let run = || run_gpu(&g, &belief, &trajs, Sensor::default(), None).1;
    let (a, b) = (run(), run());
    assert_eq!(a.grad, b.grad);
    assert_eq!(a.union_map, b.union_map);
    assert_eq!(a.sums, b.sums);
}

#[test]
fn bad_plans_are_refused() {
    let Some(g) = setup() else { return };
    let belief = BeliefMap { height: 8, width: 8, data: vec![0.5; 64] };
    assert!(VisibilityPlan::new(&g.ctx, &g.kernels, &belief, &[], Sensor::default(), None).is_err());
    assert!(VisibilityPlan::new(&g.ctx, &g.kernels, &belief, &[3, 0], Sensor::default(), None).is_err());
    let bad = Sensor { r_max: -1.0, ..Sensor::default() };
    let e = VisibilityPlan::new(&g.ctx, &g.kernels, &belief, &[3], bad, None).err().unwrap();
    assert!(e.to_string().starts_with("r_max:"), "{e}");
    let plan = VisibilityPlan::new(&g.ctx, &g.kernels, &belief, &[3], Sensor::default(), None).unwrap();
    assert!(plan.set_poses(&g.ctx, &[Pose::default()]).is_err());
}

/// 72000 poses around every cell: on CPU adapters vis_forward takes them in trajectory
/// groups (llvmpipe ends an invocation's loops after 65535 iterations, and a cell walks every
/// pose near it; without the groups the later trajectories came out as V = 0) and must still
/// match the twin. A single trajectory longer than a group is refused there, naming the cap.
#[test]
fn many_poses_around_every_cell() {
    use diffippo_gpu::kernels::visibility::GROUP_POSES;
    let Some(g) = setup() else { return };
    let seed = fresh_seed();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (h, w) = (36, 36);
    let belief = random_belief(&mut rng, h, w, 0.0);
    let trajs = random_trajs(&mut rng, h, w, 40, 1800, 2.0);
    assert!(trajs.iter().map(|t| t.len()).sum::<usize>() > 65535);
    compare(&g, &belief, &trajs, Sensor::default(), None);
    // and the portable forward kernel (no subgroups)
    let portable = Gpu { kernels: VisibilityKernels::with_subgroups(&g.ctx, false).unwrap(), ctx: g.ctx };
    compare(&portable, &belief, &trajs, Sensor::default(), None);
    let g = portable;
    if g.ctx.info.device_type == wgpu::DeviceType::Cpu {
        let e = VisibilityPlan::new(&g.ctx, &g.kernels, &belief, &[GROUP_POSES], Sensor::default(), None)
            .err()
            .expect("refused");
        assert!(e.to_string().contains("65535"), "{e}");
    }
}

#[test]
fn beliefs_near_f32s_largest_and_huge_headings_score_as_on_the_twin() {
    // issue 28: a belief near 3e38 overflowed the GPU's f32 sums (P_det NaN) and headings of
    // 1e9 or 1e30 rad lost every digit in f32. Stated: union P_det, per-trajectory P_det and
    // coverage within 1e-4 of the twin's on fresh random inputs.
    use diffippo_gpu::kernels::visibility::run_visibility;
    use diffippo_gpu::trajectory::{Trajectory, TrajectorySet};
    let Some(g) = setup() else { return };
    let seed = fresh_seed();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (h, w) = (48, 40);
    let mut belief = random_belief(&mut rng, h, w, 0.1);
    let top = belief.data.iter().copied().filter(|v| v.is_finite()).fold(0.0f32, f32::max);
    for v in &mut belief.data {
        *v = *v / top * 3.0e38;
    }
    let mut trajs = random_trajs(&mut rng, h, w, 3, 20, 2.0);
    for (k, t) in trajs.iter_mut().enumerate() {
        for p in t.iter_mut() {
            p.theta += [1e9, 1e30, -7e12][k];
        }
    }
    let sensor = Sensor::default();
    let set = TrajectorySet::new(
        trajs.iter().enumerate().map(|(i, p)| Trajectory { id: i as u32, poses: p.clone() }).collect(),
    );
    let out = run_visibility(&g.ctx, &g.kernels, &belief, &set, sensor, VisRequest::default()).unwrap();
    let s = out.sums.unwrap();
    let f = twin::forward(&belief, &trajs, &sensor);
    let got: Vec<f64> = [s.union_bv / s.belief, s.union_v]
        .into_iter()
        .chain(s.per_traj.iter().flat_map(|t| [t.0 / s.belief, t.1]))
        .collect();
    let want: Vec<f64> = [f.sums.union_bv / f.sums.belief, f.sums.union_v]
        .into_iter()
        .chain(f.sums.per_traj.iter().flat_map(|t| [t.0 / f.sums.belief, t.1]))
        .collect();
    assert!(got.iter().all(|v| v.is_finite()), "seed {seed}: {got:?}");
    assert_close(&format!("seed {seed}: P_det and coverage sums"), &got, &want, 1e-4, 1e-3);
}

/// Issue 28 point 10: a property test that random finite inputs score the same on the GPU
/// and the twin: maps of any shape from 1 x 1 to 40 x 40, beliefs scaled anywhere from 1e-30
/// to 1e30 with cells removed, teams of 1 to 4, poses inside and far outside the map, and
/// headings offset by up to 1e15 rad. Stated: union P_det and coverage, and each
/// trajectory's, within 1e-4 + 1e-3 relative of the twin's. Fresh cases every run
/// (proptest's random seed; a failure prints the case), FUZZ_CASES of them (default 64).
#[test]
fn random_finite_inputs_score_the_same_on_the_gpu_and_the_twin() {
    use diffippo_gpu::kernels::visibility::run_visibility;
    use diffippo_gpu::trajectory::{Trajectory, TrajectorySet};
    use proptest::prelude::*;
    use proptest::test_runner::{Config, FileFailurePersistence, TestRunner};
    let Some(g) = setup() else { return };
    let cases = std::env::var("FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(64);
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: Some(Box::new(FileFailurePersistence::Off)),
        ..Config::default()
    });
    let case =
        (any::<u64>(), 1usize..40, 1usize..40, 1usize..5, 1usize..24, -30i32..30, 0i32..15, 0.0f64..0.3, 0.0f64..200.0);
    runner
        .run(&case, |(seed, h, w, k, t, scale, turns, removed, margin)| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut belief = random_belief(&mut rng, h, w, removed);
            let s = 10f32.powi(scale);
            belief.data.iter_mut().for_each(|v| *v *= s);
            let mut trajs = random_trajs(&mut rng, h, w, k, t, margin);
            let offset = 10f64.powi(turns) * std::f64::consts::TAU;
            trajs.iter_mut().flatten().for_each(|p| p.theta += offset);
            let sensor = Sensor::default();
            let set = TrajectorySet::new(
                trajs.iter().enumerate().map(|(i, p)| Trajectory { id: i as u32, poses: p.clone() }).collect(),
            );
            let out = run_visibility(&g.ctx, &g.kernels, &belief, &set, sensor, VisRequest::default()).unwrap();
            let gs = out.sums.unwrap();
            let f = twin::forward(&belief, &trajs, &sensor);
            let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
            let got: Vec<f64> = [ratio(gs.union_bv, gs.belief), gs.union_v]
                .into_iter()
                .chain(gs.per_traj.iter().flat_map(|p| [ratio(p.0, gs.belief), p.1]))
                .collect();
            let want: Vec<f64> = [ratio(f.sums.union_bv, f.sums.belief), f.sums.union_v]
                .into_iter()
                .chain(f.sums.per_traj.iter().flat_map(|p| [ratio(p.0, f.sums.belief), p.1]))
                .collect();
            prop_assert!(got.iter().all(|v| v.is_finite()), "{:?}", got);
            for (a, b) in got.iter().zip(&want) {
                prop_assert!((a - b).abs() <= 1e-4 + 1e-3 * b.abs(), "GPU {:?} vs twin {:?}", got, want);
            }
            Ok(())
        })
        .unwrap();
}
