//! The sampler kernels against their CPU twins, and whole plans: reproducible for a seed,
//! start poses imposed, coverage guidance raising J.
mod common;

use diffippo_gpu::belief::synthetic;
use diffippo_gpu::gpu::Engine;
use diffippo_gpu::model::unet::{UnetConfig, Weights};
use diffippo_gpu::planner::diffusion::kernels::{DiffKernel, DiffKernels, DiffParams};
use diffippo_gpu::planner::diffusion::sampler::{gauss, poses_cpu, step_cpu, StepInputs};
use diffippo_gpu::planner::diffusion::{GpuSampler, SampleOpts, Sampler, Schedule};
use diffippo_gpu::reference::visibility::objective;
use diffippo_gpu::sensor::Sensor;
use diffippo_gpu::trajectory::Pose;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn seed() -> u64 {
    let s = std::env::var("DIFFIPPO_TEST_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
    });
    eprintln!("DIFFIPPO_TEST_SEED={s}");
    s
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

const K: usize = 3;
const T: usize = 16;
const SIZE: usize = 96;

fn sampler(engine: &Engine, s: u64) -> GpuSampler {
    let weights = Weights::random(&UnetConfig::tiny(), s).unwrap();
    let belief = synthetic::gaussians(SIZE, SIZE, 3, s);
    GpuSampler::new(engine, &weights, &belief, K, T, Sensor::default()).unwrap()
}

#[test]
fn sampler_kernels_match_their_twins() {
    let Some(engine) = common::engine() else { return };
    let s = seed();
    let mut rng = ChaCha8Rng::seed_from_u64(s);
    let dk = engine.kernels::<DiffKernels>().unwrap();
    let n = K * 4 * T;
    let seed32 = rng.random::<u32>();
    let init = |starts: Option<&[f32]>| {
        let p = DiffParams::init(n, 4, T, seed32, starts.is_some());
        dk.run_once(&engine.ctx, DiffKernel::Init, &p, [&[], &[], starts.unwrap_or(&[]), &[]], n, n).unwrap()
    };

    let init_noise = init(None);
    let init = |starts| init(Some(starts));
    let want: Vec<f64> = (0..n).map(|i| gauss(seed32, 0, i as u32)).collect();
    common::assert_close("diff_init noise", &f64s(&init_noise), &want, 1e-5, 1e-4);
    let starts: Vec<f32> = (0..K * 4).map(|_| rng.random_range(-0.5f32..0.5)).collect();
    let init = init(&starts);
    for b in 0..K {
        for c in 0..4 {
            assert_eq!(init[(b * 4 + c) * T], starts[b * 4 + c], "inpainted start of trajectory {b}");
        }
    }

    let schedule = Schedule::scaled_linear(150);
    for sampler_kind in [Sampler::Ddpm, Sampler::Ddim { steps: 25, eta: 0.7 }] {
        let steps = schedule.steps(sampler_kind);
        let coefs = steps[rng.random_range(0..steps.len() - 1)];
        let x: Vec<f32> = (0..n).map(|_| rng.random_range(-1.5f32..1.5)).collect();
        let eps: Vec<f32> = (0..n).map(|_| rng.random_range(-1.5f32..1.5)).collect();
        let grad: Vec<f32> = (0..K * T * 4).map(|_| rng.random_range(-1e-3f32..1e-3)).collect();
        let inputs = StepInputs {
            coefs,
            seed: seed32,
            stream: 7,
            noise: coefs.sigma > 0.0,
            starts: Some(&starts),
            guidance: Some((&grad, 0.5)),
            smooth: 0.01,
            width: SIZE as f64,
            height: SIZE as f64,
        };
        let p = DiffParams::step(n, 4, T, &inputs, true);
        let got = dk.run_once(&engine.ctx, DiffKernel::Step, &p, [&x, &eps, &starts, &grad], n, n).unwrap();
        let want = step_cpu(&x, &eps, K, 4, T, &inputs);
        common::assert_close(&format!("diff_step {sampler_kind:?} t={}", coefs.t), &f64s(&got), &want, 1e-4, 1e-4);

        let p = DiffParams::poses(K * T, 4, T, &coefs, SIZE as f64, SIZE as f64);
        let raw = dk.run_once(&engine.ctx, DiffKernel::Poses, &p, [&x, &eps, &[], &[]], K * T, 2 * K * T * 4).unwrap();
        let got: Vec<&[f32]> = raw[K * T * 4..].chunks(4).collect();
        let want = poses_cpu(&x, &eps, K, 4, T, &coefs, SIZE as f64, SIZE as f64);
        for (p, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!((g[0] as f64 - w[0]).abs() < 1e-3 && (g[1] as f64 - w[1]).abs() < 1e-3, "pose {p}: {g:?} vs {w:?}");
            let dth =
                (g[2] as f64 - w[2] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            assert!(dth.abs() < 1e-4, "pose {p} heading: {g:?} vs {w:?}");
            assert_eq!(g[3], 0.0);
        }
    }
}

fn opts(seed: u64, guidance: f64) -> SampleOpts {
    SampleOpts {
        horizon: T,
        sampler: Sampler::Ddim { steps: 10, eta: 1.0 },
        guidance_scale: guidance,
        guidance_every: 1,
        smooth_scale: 0.0,
        seed,
        sensor: Sensor::default(),
        guidance_weight: Default::default(),
    }
}

#[test]
fn plans_are_reproducible_and_keep_their_starts() {
    let Some(engine) = common::engine() else { return };
    let ctx = &engine;
    let s = seed();
    let smp = sampler(ctx, s);
    let starts = vec![Pose::new(5.0, 6.0, 0.3), Pose::new(20.0, 10.0, -2.0), Pose::new(40.0, 30.0, 3.0)];
    let (a, timing) = smp.sample(ctx, Some(&starts), &opts(11, 0.5), None).unwrap();
    assert_eq!(timing.steps, 10);
    assert_eq!(timing.guided_steps, 10);
    let (b, _) = smp.sample(ctx, Some(&starts), &opts(11, 0.5), None).unwrap();
    let (c, _) = smp.sample(ctx, Some(&starts), &opts(12, 0.5), None).unwrap();
    assert_eq!(a.trajectories, b.trajectories, "same seed, same adapter: same trajectories");
    assert_ne!(a.trajectories, c.trajectories, "another seed gives other trajectories");
    assert_eq!(a.trajectories.len(), K);
    for (tr, st) in a.trajectories.iter().zip(&starts) {
        assert_eq!(tr.poses.len(), T);
        let p = tr.poses[0];
        assert!((p.x - st.x).abs() < 1e-3 && (p.y - st.y).abs() < 1e-3, "start {p:?} vs {st:?}");
        assert!((p.theta - st.theta).abs() < 1e-4, "start heading {p:?} vs {st:?}");
        for q in &tr.poses {
            assert!(q.x >= 0.0 && q.y >= 0.0 && q.x <= (SIZE - 1) as f64 && q.y <= (SIZE - 1) as f64);
        }
    }
    // DDPM walks all 150 steps; guidance every 5 guides 30 of them
    let o = SampleOpts { sampler: Sampler::Ddpm, guidance_every: 5, ..opts(3, 0.5) };
    let (_, timing) = smp.sample(ctx, None, &o, None).unwrap();
    assert_eq!((timing.steps, timing.guided_steps), (150, 30));
}

#[test]
fn x0_is_clipped_to_the_map_for_positions_and_to_one_for_headings() {
    // one pose whose predicted x0 is 0.8 in every channel: a DDPM step moves x towards
    // a x0 + c x with x0 = 0.5 for x and y (the map's edge) and 0.8 for sin and cos
    let st = Schedule::scaled_linear(150).steps(Sampler::Ddpm)[100];
    let x0 = 0.8f64;
    let eps = 0.3f64;
    let xv = st.sqrt_abar * x0 + st.sqrt_one_minus_abar * eps;
    let inputs = StepInputs {
        coefs: st,
        seed: 1,
        stream: 1,
        noise: false,
        starts: None,
        guidance: None,
        smooth: 0.0,
        width: 64.0,
        height: 64.0,
    };
    let got = step_cpu(&[xv as f32; 4], &[eps as f32; 4], 1, 4, 1, &inputs);
    for (ch, g) in got.iter().enumerate() {
        let clip = if ch < 2 { 0.5 } else { x0 };
        let eps_hat = (xv - st.sqrt_abar * clip) / st.sqrt_one_minus_abar;
        let want = st.a * clip + st.c * xv + st.d * eps_hat;
        assert!((g - want).abs() < 1e-5, "channel {ch}: {g} against {want}");
    }
}

#[test]
fn plans_of_a_network_on_a_box_filtered_belief_are_in_the_map_frame() {
    // the small config's encoders see the map box-filtered to 128 x 128: the poses must still
    // be encoded and decoded in the 256 x 256 map's frame (they were once in the encoders',
    // which halved every plan and clamped it into the map's upper-left quarter)
    let Some(engine) = common::engine() else { return };
    let s = seed();
    let cfg = UnetConfig { horizon: T, ..UnetConfig::small() };
    let weights = Weights::random(&cfg, s).unwrap();
    let belief = synthetic::gaussians(256, 256, 3, s);
    let smp = GpuSampler::new(&engine, &weights, &belief, 2, T, Sensor::default()).unwrap();
    assert_eq!((smp.net.height, smp.net.width), (128, 128));
    let starts = vec![Pose::new(200.0, 230.0, 0.3), Pose::new(250.0, 10.0, -2.0)];
    let (a, _) = smp.sample(&engine, Some(&starts), &opts(5, 0.5), None).unwrap();
    for (tr, st) in a.trajectories.iter().zip(&starts) {
        let p = tr.poses[0];
        assert!((p.x - st.x).abs() < 1e-2 && (p.y - st.y).abs() < 1e-2, "start {p:?} vs {st:?}");
    }
    // the random network's scribbles spread over the whole map, not a quarter of it (the bug
    // put every pose there; one seed in a hundred gave exactly half, which the old bound of
    // more than half refused: DIFFIPPO_TEST_SEED=1798205602275249147)
    let far = a.trajectories.iter().flat_map(|t| &t.poses).filter(|q| q.x > 128.0 || q.y > 128.0).count();
    assert!(far >= T / 2, "{far} of {} poses beyond the upper-left quarter", 2 * T);
}

/// J unguided, at guidance scale 0.05 and at scale 2 of the plans of `seeds` (deterministic
/// DDIM 25), on a network and belief of seed `s` whose last layer is zero: such a network
/// predicts eps = 0, so DDIM keeps x0 fixed and guidance alone moves it. To first order a
/// small step along the gradient of J cannot lower J, so no plan may lose J at the small
/// scale. That fails for a wrong sign, or for a gradient of J at other poses than the
/// output's (as when guidance saw the poses beyond the map edge that the output clamps onto
/// it: then 1 of 288 plans lost J at every scale, linearly in the scale, and 4 lost up to 8 %
/// at scale 2). At scale 2 a step could overshoot in principle; over 384 plans of 8 seeds it
/// never lowered J (smallest gain +0.3 %, smallest mean of eight plans +0.117), so a fall of
/// 2 % is a fault. Returns the mean gain at scale 2.
fn guidance_gain(ctx: &Engine, s: u64, seeds: std::ops::Range<u64>) -> f64 {
    let mut weights = Weights::random(&UnetConfig::tiny(), s).unwrap();
    for n in ["final.1.weight", "final.1.bias"] {
        weights.tensors.get_mut(n).unwrap().data.iter_mut().for_each(|v| *v = 0.0);
    }
    let belief = synthetic::gaussians(SIZE, SIZE, 3, s);
    let sensor = Sensor::default();
    let smp = GpuSampler::new(ctx, &weights, &belief, K, T, sensor).unwrap();
    let n = seeds.end - seeds.start;
    let mut gain = 0.0;
    for plan in seeds {
        let j = |g: f64| {
            let o = SampleOpts { sampler: Sampler::Ddim { steps: 25, eta: 0.0 }, ..opts(plan, g) };
            let (set, _) = smp.sample(ctx, None, &o, None).unwrap();
            let trajs: Vec<Vec<Pose>> = set.trajectories.iter().map(|t| t.poses.clone()).collect();
            objective(&belief, &trajs, &sensor)
        };
        let (plain, small, guided) = (j(0.0), j(0.05), j(2.0));
        eprintln!("plan {plan}: J unguided {plain:.5}, scale 0.05 {small:.5}, scale 2 {guided:.5}");
        assert!(small >= plain - 1e-5, "plan {plan}: a small guidance step must not lower J: {small} vs {plain}");
        assert!(guided >= plain * 0.98, "plan {plan}: guidance at scale 2 must not lower J: {guided} vs {plain}");
        gain += (guided - plain) / n as f64;
    }
    gain
}

#[test]
fn coverage_guidance_raises_j() {
    let Some(engine) = common::engine() else { return };
    let ctx = &engine;
    let s = seed();
    let gain = guidance_gain(ctx, s, s..s + 8);
    assert!(gain > 0.05, "guidance should raise J on average, by {gain}");
}

#[test]
fn guidance_keeps_j_on_plans_that_once_lost_it() {
    // Plans of a CI run (J 0.4813 -> 0.4434 at scale 2) and an earlier one (0.4173 -> 0.4169 at
    // 0.05, -> 0.4080 at 2) that lost J while guidance saw poses beyond the map edge.
    let Some(engine) = common::engine() else { return };
    let ctx = &engine;
    for (s, plan) in [(1797342815966625432, 1), (1797303184275639799, 2)] {
        guidance_gain(ctx, s, s + plan..s + plan + 1);
    }
}

#[test]
fn guidance_weights_follow_their_definitions() {
    use diffippo_gpu::planner::diffusion::GuidanceWeight;
    let sch = Schedule::scaled_linear(150);
    for sampler in [Sampler::Ddpm, Sampler::Ddim { steps: 25, eta: 0.0 }] {
        let steps = sch.steps(sampler);
        for (i, c) in steps.iter().enumerate() {
            assert_eq!(GuidanceWeight::Var.factor(0.5, i, c, &sch), 0.5 * c.var);
            // the authors index abar by the loop counter: about 1 at the noisiest step
            let a = GuidanceWeight::Authors.factor(0.5, i, c, &sch);
            assert_eq!(a, 0.5 * sch.alphas_cumprod[i].sqrt());
            assert!(a > 0.5 * 0.5 && a <= 0.5, "step {i}: {a}");
            assert!(c.var <= 0.021, "step {i}: var {}", c.var);
        }
    }
}

#[test]
fn candidates_are_teams_of_one_batch_and_the_best_by_j_is_kept() {
    use diffippo_gpu::planner::diffusion::{candidate_batches, DiffusionPlanner, CANDIDATE_BATCH};
    use diffippo_gpu::planner::TeamPlanner;
    let Some(engine) = common::engine() else { return };
    let s = seed();
    let engine = std::sync::Arc::new(engine);
    let weights = Weights::random(&UnetConfig::tiny(), s).unwrap();
    let belief = synthetic::gaussians(SIZE, SIZE, 3, s);
    let starts = vec![Pose::new(5.0, 6.0, 0.3), Pose::new(20.0, 10.0, -2.0)];
    let planner = |n: usize| {
        DiffusionPlanner::new(engine.clone(), weights.clone(), opts(0, 0.5), None)
            .with_total_budget(Some(60.0))
            .unwrap()
            .with_candidates(n)
            .unwrap()
    };
    assert_eq!(candidate_batches(4, 2), (1, 4), "four teams of two in one batch");
    assert_eq!(candidate_batches(20, 1), (2, 10), "batches as even as can be");
    assert_eq!(candidate_batches(3, CANDIDATE_BATCH + 1), (3, 1), "a team beyond a batch: one at a time");
    // the four teams of one grouped sampling, each guided on its own union; the first is the
    // plain plan's (the batch changes nothing for it)
    let mut grouped = GpuSampler::grouped(&engine, &weights, &belief, 2, 4, T, Sensor::default()).unwrap();
    let (all, _) = grouped.plan(&engine, &belief, &starts, &opts(7, 0.5)).unwrap();
    assert_eq!(all.trajectories.len(), 8);
    let plain = planner(1);
    let mut cut = |teams: &[diffippo_gpu::trajectory::Trajectory]| {
        // the planner's cut, through a one-candidate planner on the team's own poses
        let mut ts = diffippo_gpu::trajectory::TrajectorySet { trajectories: teams.to_vec() };
        for (i, t) in ts.trajectories.iter_mut().enumerate() {
            t.id = i as u32;
            t.poses = diffippo_gpu::planner::fit_length(&t.poses, 60.0, t.path_length() / (t.poses.len() - 1) as f64);
            t.poses[0].theta = teams[i].poses[0].theta;
        }
        ts
    };
    let teams: Vec<_> = all.trajectories.chunks(2).map(&mut cut).collect();
    assert_eq!(
        teams[0].trajectories,
        plain.plan(&belief, &starts, 7).unwrap().trajectories,
        "team 0 is the plain plan"
    );
    for team in &teams {
        assert_eq!(team.trajectories[0].poses[0], teams[0].trajectories[0].poses[0], "every team keeps the starts");
    }
    let j = |t: &diffippo_gpu::trajectory::TrajectorySet| {
        let p: Vec<Vec<Pose>> = t.trajectories.iter().map(|t| t.poses.clone()).collect();
        objective(&belief, &p, &Sensor::default())
    };
    let js: Vec<f64> = teams.iter().map(&j).collect();
    assert!(js.windows(2).any(|w| w[0] != w[1]), "the teams differ: {js:?}");
    let best = (0..4).fold(0, |b, c| if js[c] > js[b] { c } else { b });
    let (four, timing) = planner(4).plan_timed(&belief, &starts, 7).unwrap();
    assert_eq!(four.trajectories, teams[best].trajectories, "J of the candidates {js:?}");
    assert!(j(&four) >= js[0]);
    assert_eq!(timing.steps, 10, "one sampling of 10 steps for the four");
    assert!(timing.total_s >= timing.sample_s && timing.sample_s > 0.0, "{timing:?}");
    assert!(planner(1).with_candidates(0).is_err());
    assert_eq!((planner(1).name(), planner(4).name()), ("diffusion".to_string(), "diffusion+best4".to_string()));
    // two threads plan on one planner at once: they take turns on its sampler, and the time
    // each reports leaves out its wait, so the two fit in the wall time of both
    let shared = planner(2);
    let go = std::sync::Barrier::new(2);
    let t0 = std::time::Instant::now();
    let measured: Vec<f64> = std::thread::scope(|sc| {
        let hs: Vec<_> = (0..2)
            .map(|i| {
                let (shared, go, belief, starts) = (&shared, &go, &belief, &starts);
                sc.spawn(move || {
                    go.wait();
                    shared.plan_measured(belief, starts, i).unwrap().1
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let wall = t0.elapsed().as_secs_f64();
    assert!(measured.iter().sum::<f64>() <= wall, "{measured:?} in {wall} s");
}

#[test]
fn plans_from_several_threads_sample_side_by_side_as_they_would_alone() {
    use diffippo_gpu::planner::diffusion::DiffusionPlanner;
    use diffippo_gpu::planner::TeamPlanner;
    let Some(engine) = common::engine() else { return };
    let s = seed();
    let engine = std::sync::Arc::new(engine);
    let weights = Weights::random(&UnetConfig::tiny(), s).unwrap();
    let beliefs: Vec<_> = (0..4).map(|i| synthetic::gaussians(SIZE, SIZE, 3, s ^ i)).collect();
    let starts = vec![Pose::new(5.0, 6.0, 0.3)];
    let planner =
        |n: usize| DiffusionPlanner::new(engine.clone(), weights.clone(), opts(0, 0.5), None).with_samplers(n);
    assert!(planner(0).is_err(), "no sampler at all is refused");
    let alone = planner(1).unwrap();
    let want: Vec<_> = beliefs.iter().enumerate().map(|(i, b)| alone.plan(b, &starts, i as u64).unwrap()).collect();
    assert_eq!(alone.samplers_made(), 1);
    // four threads on a planner of two samplers: each plan as it was alone, on at most two
    // devices, and both devices used (the four start together)
    let pair = planner(2).unwrap();
    let go = std::sync::Barrier::new(4);
    let got: Vec<_> = std::thread::scope(|sc| {
        let hs: Vec<_> = beliefs
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let (pair, go, starts) = (&pair, &go, &starts);
                sc.spawn(move || {
                    go.wait();
                    pair.plan(b, starts, i as u64).unwrap()
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(pair.samplers_made(), 2);
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(g.trajectories, w.trajectories, "map {i}");
    }
    // the samplers are reused: a later plan makes no third device
    assert_eq!(pair.plan(&beliefs[0], &starts, 0).unwrap().trajectories, want[0].trajectories);
    assert_eq!(pair.samplers_made(), 2);
}
