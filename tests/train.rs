//! The trainer: a tiny network trained for a few AdamW steps on a fixed batch of smooth
//! trajectories learns (its loss falls), and training is reproducible for a seed.

use candle_core::Device;
use diffippo_gpu::model::unet::{UnetConfig, Weights};
use diffippo_gpu::train::{Batch, TrainOpts, Trainer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn batch(seed: u64) -> Batch {
    batch_for(&UnetConfig::tiny(), seed)
}

fn batch_for(cfg: &UnetConfig, seed: u64) -> Batch {
    let (b, t, hw) = (4, 16, 32);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x0 = Vec::new();
    for _ in 0..b {
        let (x, y, th) = (
            rng.random_range(-0.3f32..0.3),
            rng.random_range(-0.3f32..0.3),
            rng.random_range(0.0f32..std::f32::consts::TAU),
        );
        for s in 0..t {
            let d = s as f32 * 0.02;
            x0.extend([x + d * th.cos(), y + d * th.sin(), th.sin(), th.cos()]);
        }
    }
    let belief: Vec<f32> = (0..b * hw * hw).map(|_| rng.random_range(0.0f32..1.0)).collect();
    Batch::new(cfg, &x0, &belief, b, t, hw, hw, &Device::Cpu).unwrap()
}

/// Total losses of `steps` AdamW steps on a fixed batch: with `fixed`, at the same diffusion
/// steps and noise every time (a fixed objective), else freshly drawn.
fn losses(seed: u64, steps: usize, fixed: bool) -> Vec<f64> {
    losses_of(&UnetConfig::tiny(), seed, steps, fixed)
}

fn losses_of(cfg: &UnetConfig, seed: u64, steps: usize, fixed: bool) -> Vec<f64> {
    let weights = Weights::random(cfg, seed).unwrap();
    let opts = TrainOpts { lr: 3e-3, seed, warmup: 1, norm_steps: 1, ..TrainOpts::default() };
    let mut tr = Trainer::new(&weights, opts, &Device::Cpu).unwrap();
    let b = batch_for(cfg, seed);
    let ks = [3, 40, 90, 140];
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 1);
    let noise: Vec<f32> = (0..b.x0.elem_count()).map(|_| rng.random_range(-1.7f32..1.7)).collect();
    let eps = candle_core::Tensor::from_vec(noise, b.x0.shape(), &Device::Cpu).unwrap();
    (0..steps).map(|_| if fixed { tr.step_at(&b, &ks, &eps) } else { tr.step(&b) }.unwrap().total).collect()
}

#[test]
fn a_tiny_network_learns() {
    let l = losses(5, 40, true);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (first, last) = (mean(&l[..8]), mean(&l[32..]));
    eprintln!("loss: first 8 steps {first:.4}, last 8 {last:.4}");
    assert!(l.iter().all(|v| v.is_finite()), "{l:?}");
    assert!(last < 0.7 * first, "the loss did not fall: {first:.4} -> {last:.4} ({l:?})");
}

#[test]
fn a_tiny_network_with_pose_features_learns() {
    // the trainer reads the pose features at the noisy sample's poses, from each map's planes
    let cfg = UnetConfig { pose_grid: 8, ..UnetConfig::tiny() };
    let l = losses_of(&cfg, 6, 40, true);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (first, last) = (mean(&l[..8]), mean(&l[32..]));
    eprintln!("loss with pose features: first 8 steps {first:.4}, last 8 {last:.4}");
    assert!(last < 0.7 * first, "the loss did not fall: {first:.4} -> {last:.4} ({l:?})");
}

#[test]
fn min_snr_weighting_scales_each_sample_by_its_step() {
    use diffippo_gpu::planner::diffusion::Schedule;
    use diffippo_gpu::train::LossWeights;
    let cfg = UnetConfig::tiny();
    let weights = Weights::random(&cfg, 4).unwrap();
    let b = batch(4);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let noise: Vec<f32> = (0..b.x0.elem_count()).map(|_| rng.random_range(-1.7f32..1.7)).collect();
    let eps = candle_core::Tensor::from_vec(noise, b.x0.shape(), &Device::Cpu).unwrap();
    let abar = Schedule::of(&cfg).alphas_cumprod;
    let diffusion = |gamma: f64, k: usize| {
        let loss = LossWeights { snr_gamma: gamma, ..LossWeights::default() };
        let mut tr = Trainer::new(&weights, TrainOpts { loss, ..TrainOpts::default() }, &Device::Cpu).unwrap();
        tr.step_at(&b, &[k; 4], &eps).unwrap().diffusion
    };
    for k in [2usize, 60, 149] {
        let snr = abar[k] / (1.0 - abar[k]);
        let want = (5.0 / snr).min(1.0) * diffusion(0.0, k);
        let got = diffusion(5.0, k);
        assert!((got - want).abs() <= 1e-6 * want, "step {k} (SNR {snr:.3}): {got} against {want}");
    }
    // nearly clean steps lose weight, noisy ones keep it
    assert!(LossWeights { snr_gamma: 5.0, ..LossWeights::default() }.noise_weight(abar[2]) < 0.1);
    assert_eq!(LossWeights { snr_gamma: 5.0, ..LossWeights::default() }.noise_weight(abar[149]), 1.0);
    // the v-prediction loss: |eps_hat - eps|^2 / abar
    let v = |k: usize| {
        let loss = LossWeights { v_loss: true, ..LossWeights::default() };
        let mut tr = Trainer::new(&weights, TrainOpts { loss, ..TrainOpts::default() }, &Device::Cpu).unwrap();
        tr.step_at(&b, &[k; 4], &eps).unwrap().diffusion
    };
    for k in [2usize, 149] {
        let want = diffusion(0.0, k) / abar[k];
        assert!((v(k) - want).abs() <= 1e-6 * want, "v loss at step {k}: {} against {want}", v(k));
    }
}

#[test]
fn a_fresh_trainer_keeps_no_graph_in_its_state() {
    // the EMA started as copy() of the variables, which records a Copy op: every step then
    // chained its average onto the earlier ones and a fresh run grew by 90 MB a step
    let weights = Weights::random(&UnetConfig::tiny(), 2).unwrap();
    let mut tr = Trainer::new(&weights, TrainOpts { warmup: 1, ..TrainOpts::default() }, &Device::Cpu).unwrap();
    assert!(tr.state_is_detached(), "before the first step");
    let b = batch(2);
    for _ in 0..2 {
        tr.step(&b).unwrap();
        assert!(tr.state_is_detached(), "after step {}", tr.step);
    }
}

#[test]
fn belief_sensitivity_measures_how_much_the_belief_moves_eps() {
    use diffippo_gpu::app::train::belief_sensitivity;
    use diffippo_gpu::map::BeliefMap;
    let w = Weights::random(&UnetConfig::tiny(), 4).unwrap();
    let map = |seed: u64| diffippo_gpu::belief::synthetic::gaussians(32, 32, 3, seed);
    let (a, b) = (map(1), map(2));
    let same = belief_sensitivity(&w, &[a.clone(), a.clone(), a.clone()], 3).unwrap();
    assert_eq!(same, 0.0);
    let differ = belief_sensitivity(&w, &[a.clone(), b.clone()], 3).unwrap();
    assert!(differ > 0.0 && differ < 1.0, "{differ}");
    // a network whose context ignores the belief embedding: the encoders feed only the
    // bottleneck's cross-attention; zero its output too and eps cannot depend on the belief
    let mut blind = w.clone();
    for (n, t) in blind.tensors.iter_mut() {
        if n.starts_with("belief_encoder.net.8") || n.starts_with("mid_cross_attn.to_out") {
            t.data.iter_mut().for_each(|v| *v = 0.0);
        }
    }
    let none: Vec<BeliefMap> = vec![a, b];
    assert_eq!(belief_sensitivity(&blind, &none, 3).unwrap(), 0.0);
}

#[test]
fn training_is_reproducible_for_a_seed() {
    assert_eq!(losses(9, 3, false), losses(9, 3, false));
}

/// Each symmetry of the square moves a map's cells and a pose the same way: a cell marked
/// in the map lands where the transformed pose of its centre lies, and a step along a
/// pose's heading becomes a step along the transformed heading.
#[test]
fn dihedral_symmetries_move_maps_and_poses_together() {
    use diffippo_gpu::train::Dihedral;
    use diffippo_gpu::trajectory::Pose;
    let mut rng = ChaCha8Rng::seed_from_u64(rand::random());
    for n in [7usize, 8] {
        let mut seen = std::collections::HashSet::new();
        for d in Dihedral::ALL {
            let (i, j) = (rng.random_range(0..n), rng.random_range(0..n));
            let mut m = vec![0f32; n * n];
            m[i * n + j] = 1.0;
            let moved = d.map(&m, n);
            let k = moved.iter().position(|&v| v == 1.0).unwrap();
            assert_eq!(moved.iter().filter(|&&v| v != 0.0).count(), 1);
            let th = rng.random_range(-3.0..3.0);
            let p = d.pose(&Pose::new(j as f64, i as f64, th), n);
            assert!((p.x - (k % n) as f64).abs() < 1e-9 && (p.y - (k / n) as f64).abs() < 1e-9, "{d:?}");
            let q = d.pose(&Pose::new(j as f64 + th.cos(), i as f64 + th.sin(), th), n);
            let dir = (q.y - p.y).atan2(q.x - p.x);
            assert!((dir - p.theta).sin().abs() < 1e-9 && (dir - p.theta).cos() > 0.0, "{d:?} heading");
            // the eight are distinct
            let probe: Vec<i64> = [(1.0, 2.0), (3.0, 1.0)]
                .iter()
                .flat_map(|&(x, y)| {
                    let p = d.pose(&Pose::new(x, y, 0.0), n);
                    [p.x.round() as i64, p.y.round() as i64]
                })
                .collect();
            seen.insert(probe);
        }
        assert_eq!(seen.len(), 8);
    }
}

/// The coverage loss's gradient with respect to the encoded trajectory (x/W - 0.5,
/// y/H - 0.5, sin, cos) matches central finite differences of the loss.
#[test]
fn coverage_loss_gradient_matches_finite_differences() {
    use diffippo_gpu::sensor::Sensor;
    use diffippo_gpu::train::coverage_loss;
    let mut rng = ChaCha8Rng::seed_from_u64(rand::random());
    let (b, t, h, w) = (2usize, 6usize, 40usize, 48usize);
    let maps: Vec<Vec<f32>> = (0..b).map(|_| (0..h * w).map(|_| rng.random_range(0.0f32..1.0)).collect()).collect();
    let x: Vec<f32> = (0..b * t)
        .flat_map(|_| {
            let th = rng.random_range(-3.0f32..3.0);
            let r = rng.random_range(0.7f32..1.3);
            [rng.random_range(-0.3f32..0.3), rng.random_range(-0.3f32..0.3), r * th.sin(), r * th.cos()]
        })
        .collect();
    let s = Sensor::default();
    let (l, g) = coverage_loss(&x, b, t, &maps, h, w, &s);
    assert!(l > 0.0 && l < 1.0, "{l}");
    for _ in 0..16 {
        let i = rng.random_range(0..x.len());
        let at = |d: f32| {
            let mut v = x.clone();
            v[i] += d;
            coverage_loss(&v, b, t, &maps, h, w, &s).0
        };
        let e = 1e-4f32;
        let (lo, mid, hi) = (at(-e), at(0.0), at(e));
        let fd = (hi - lo) / (2.0 * e as f64);
        // the paper's sensor has kinks (|angle| at 0, the range cut): where one lies within e
        // the analytic gradient is a one-sided slope, so it must lie between the two
        let (left, right) = ((mid - lo) / e as f64, (hi - mid) / e as f64);
        let tol = 2e-4 + 2e-2 * fd.abs();
        let gi = g[i] as f64;
        assert!(
            (gi - fd).abs() <= tol || (gi >= left.min(right) - tol && gi <= left.max(right) + tol),
            "channel {} of pose {}: {} against {fd} (one-sided {left}, {right})",
            i % 4,
            i / 4,
            g[i]
        );
    }
}

/// Saving a checkpoint and continuing in a fresh trainer gives exactly the weights of the
/// uninterrupted run.
#[test]
fn a_resumed_trainer_continues_exactly() {
    use diffippo_gpu::train::checkpoint;
    let d = tempfile::tempdir().unwrap();
    let weights = Weights::random(&UnetConfig::tiny(), 4).unwrap();
    let opts = TrainOpts { lr: 1e-3, seed: 4, warmup: 2, norm_steps: 3, ..TrainOpts::default() };
    let b = batch(4);
    let mut straight = Trainer::new(&weights, opts.clone(), &Device::Cpu).unwrap();
    for _ in 0..4 {
        straight.step(&b).unwrap();
    }
    let mut first = Trainer::new(&weights, opts.clone(), &Device::Cpu).unwrap();
    first.step(&b).unwrap();
    first.step(&b).unwrap();
    let ck = d.path().join("run.ckpt");
    checkpoint::save(&first, &serde_json::json!({}), &ck).unwrap();
    let mut resumed =
        Trainer::new(&Weights::random(&UnetConfig::tiny(), 99).unwrap(), TrainOpts::default(), &Device::Cpu).unwrap();
    let h = checkpoint::load_into(&mut resumed, &ck).unwrap();
    assert_eq!(h.step, 2);
    resumed.step(&b).unwrap();
    resumed.step(&b).unwrap();
    assert_eq!(resumed.step, 4);
    for ema in [false, true] {
        let (a, r) = (straight.weights(ema).unwrap(), resumed.weights(ema).unwrap());
        for (n, t) in &a.tensors {
            assert_eq!(t.data, r.tensors[n].data, "{n} (ema {ema})");
        }
    }
    // a weights file is not a checkpoint
    let wf = d.path().join("w.safetensors");
    std::fs::write(&wf, weights.to_bytes(false).unwrap()).unwrap();
    let e = checkpoint::load_into(&mut resumed, &wf).err().unwrap().to_string();
    assert!(e.contains("not a training checkpoint"), "{e}");
}

fn bin() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_diffippo-gpu"))
}

fn ok(c: &mut std::process::Command) -> String {
    let o = c.output().unwrap();
    assert!(o.status.success(), "{:?}: {}", c, String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// `train` end to end on a tiny network: expert data from `dataset --expert`, a run killed
/// mid-way and resumed from its checkpoint ends with exactly the weights of an uninterrupted
/// run, validation plans run on the GPU, the loss falls, and bad input names the flag.
#[test]
fn train_command_resumes_after_a_kill() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    let val = d.path().join("val");
    let s = |p: &std::path::Path| p.display().to_string();
    ok(bin()
        .args(["dataset", "--kind", "blobs", "--count", "6", "--size", "32", "--seed", "3", "--expert", "lawnmower"])
        .args(["--expert-poses", "16", "--budget", "120", "--out", &s(&data)]));
    ok(bin().args(["dataset", "--kind", "mixed", "--count", "2", "--size", "32", "--seed", "4", "--out", &s(&val)]));
    let train = |out: &std::path::Path, steps: u64, extra: &[&str]| {
        let mut c = bin();
        c.args([
            "train",
            "--config",
            "tiny",
            "--horizon",
            "16",
            "--batch",
            "4",
            "--lr",
            "5e-3",
            "--warmup",
            "5",
            "--seed",
            "5",
        ])
        .args(["--dataset", &s(&data), "--out", &s(out), "--steps", &steps.to_string(), "--json"])
        .args(extra);
        c
    };
    let straight = d.path().join("straight.safetensors");
    let report: serde_json::Value = serde_json::from_str(&ok(&mut train(
        &straight,
        100,
        &["--val", &s(&val), "--val-every", "50", "--val-maps", "2"],
    )))
    .unwrap();
    assert_eq!(report["steps"], 100);
    let v = &report["validation"];
    assert!(v["detection"].as_f64().unwrap() > 0.0 && v["detection"].as_f64().unwrap() <= 1.0, "{report}");
    assert!(v["belief_sensitivity"].as_f64().unwrap() > 0.0, "{report}");
    assert!(std::fs::metadata(straight.with_extension("png")).unwrap().len() > 1000);
    // the loss falls: the run's history is in its checkpoint
    let ck = std::fs::read(straight.with_extension("ckpt")).unwrap();
    let h = diffippo_gpu::train::checkpoint::header(&ck, "ckpt").unwrap();
    let losses = h.run["losses"].as_array().unwrap();
    let diff = |i: usize| losses[i]["diffusion"].as_f64().unwrap();
    let n = losses.len();
    assert_eq!(n, 10, "one record per 10 steps");
    let last = (diff(n - 1) + diff(n - 2) + diff(n - 3)) / 3.0;
    assert!(last < 0.9 * diff(0), "diffusion loss {} -> {last}", diff(0));
    assert_eq!(h.run["validations"].as_array().unwrap().len(), 2);
    // the shipped file loads as weights of the tiny config
    let w = Weights::load(&straight).unwrap();
    assert_eq!(w.config.dim, UnetConfig::tiny().dim);

    let killed = d.path().join("killed.safetensors");
    let mut child = train(&killed, 100_000, &["--checkpoint-every", "0.05"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let ckpt = killed.with_extension("ckpt");
    let t0 = std::time::Instant::now();
    let step = loop {
        std::thread::sleep(std::time::Duration::from_millis(100));
        if let Ok(b) = std::fs::read(&ckpt) {
            let h = diffippo_gpu::train::checkpoint::header(&b, "ckpt").unwrap();
            if h.step >= 8 {
                break h.step;
            }
        }
        assert!(t0.elapsed().as_secs() < 300, "no checkpoint appeared");
    };
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!killed.exists(), "a killed run writes no weights");
    let step = diffippo_gpu::train::checkpoint::header(&std::fs::read(&ckpt).unwrap(), "ckpt").unwrap().step.max(step);
    let total = step + 5;
    let resumed: serde_json::Value =
        serde_json::from_str(&ok(&mut train(&killed, total, &["--resume", &s(&ckpt)]))).unwrap();
    let from = resumed["resumed_from"].as_u64().unwrap();
    assert!(from >= 8 && from <= total, "{resumed}");
    let whole = d.path().join("whole.safetensors");
    ok(&mut train(&whole, total, &[]));
    // (compared tensor by tensor: safetensors writes its metadata map in hash order)
    let (a, b) = (Weights::load(&killed).unwrap(), Weights::load(&whole).unwrap());
    assert_eq!(a.tensors.len(), b.tensors.len());
    for (n, t) in &a.tensors {
        assert!(t.data == b.tensors[n].data, "{n}: the resumed run differs from the uninterrupted one");
    }

    // bad input: the flag is named, nothing is written
    let o = train(&d.path().join("bad.safetensors"), 5, &["--batch", "0"]).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--batch"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!d.path().join("bad.safetensors").exists());
    for bad in ["0", "1", "nan"] {
        let o = train(&d.path().join("bad.safetensors"), 5, &["--beta-end", bad]).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "--beta-end {bad}");
        assert!(String::from_utf8_lossy(&o.stderr).contains("--beta-end"), "{}", String::from_utf8_lossy(&o.stderr));
    }
    // the schedule a run trains with is kept in its weights
    let steep = d.path().join("steep.safetensors");
    ok(&mut train(&steep, 2, &["--beta-end", "0.1"]));
    assert_eq!(Weights::load(&steep).unwrap().config.beta_end, 0.1);
    // --init starts from given weights: one small step away from them, far from a fresh network
    let tuned = d.path().join("tuned.safetensors");
    ok(&mut train(&tuned, 1, &["--init", &s(&straight)]));
    let fresh = d.path().join("fresh.safetensors");
    ok(&mut train(&fresh, 1, &[]));
    let dist = |a: &Weights, b: &Weights| -> f64 {
        a.tensors
            .iter()
            .map(|(n, t)| t.data.iter().zip(&b.tensors[n].data).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>())
            .sum()
    };
    let (st, tu, fr) =
        (Weights::load(&straight).unwrap(), Weights::load(&tuned).unwrap(), Weights::load(&fresh).unwrap());
    assert!(
        dist(&st, &tu) < 1e-3 * dist(&st, &fr),
        "--init did not start from the weights: {} against {}",
        dist(&st, &tu),
        dist(&st, &fr)
    );
    // weights of another config are refused, naming the flag, and nothing is written
    let o = train(&d.path().join("bad.safetensors"), 5, &["--init", &s(&steep)]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--init"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!d.path().join("bad.safetensors").exists());
    let o = train(&d.path().join("bad.safetensors"), 5, &["--resume", &s(&straight)]).output().unwrap();
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("not a training checkpoint"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn maps_listed_twice_are_one_sample() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    ok(bin()
        .args(["dataset", "--kind", "blobs", "--count", "3", "--size", "32", "--seed", "3", "--expert", "lawnmower"])
        .args(["--expert-poses", "16", "--budget", "120", "--out", data.to_str().unwrap()]));
    let one = diffippo_gpu::train::data::Dataset::load(std::slice::from_ref(&data), 16).unwrap();
    assert_eq!(one.samples.len(), 3);
    // the whole manifest beside a shard's copy of it, and the folder given twice
    std::fs::copy(data.join("manifest-blobs.jsonl"), data.join("manifest-blobs-0-of-1.jsonl")).unwrap();
    let twice = diffippo_gpu::train::data::Dataset::load(&[data.clone(), data.clone()], 16).unwrap();
    assert_eq!(twice.samples.len(), 3);
}
