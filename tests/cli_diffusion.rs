//! The diffusion planner's commands end to end: plan, denoise, benchmark and bench smoke
//! runs, weight-file errors naming the tensor, reproducible output.
mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use diffippo_gpu::model::unet::{UnetConfig, Weights};

fn run(args: &[&str]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_diffippo-gpu"));
    c.env_remove("DIFFIPPO_ADAPTER");
    c.args(args).output().expect("binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn tiny_weights(dir: &Path, f16: bool) -> (PathBuf, Weights) {
    let w = Weights::random(&UnetConfig::tiny(), 5).unwrap();
    let p = dir.join(if f16 { "tiny16.safetensors" } else { "tiny.safetensors" });
    std::fs::write(&p, w.to_bytes(f16).unwrap()).unwrap();
    (p, w)
}

fn belief(dir: &Path) -> PathBuf {
    let b = diffippo_gpu::belief::synthetic::gaussians(40, 40, 3, 2);
    let p = dir.join("belief.npy");
    b.save(&p).unwrap();
    p
}

#[test]
fn plan_with_the_diffusion_planner_is_reproducible() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (w, _) = tiny_weights(dir.path(), false);
    let b = belief(dir.path());
    let out = |name: &str| dir.path().join(name);
    let args = |o: &Path| {
        vec![
            "plan".to_string(),
            "--planner".into(),
            "diffusion".into(),
            "--weights".into(),
            s(&w).into(),
            "--belief".into(),
            s(&b).into(),
            "--k".into(),
            "2".into(),
            "--horizon".into(),
            "16".into(),
            "--sampler".into(),
            "ddim".into(),
            "--steps".into(),
            "5".into(),
            "--seed".into(),
            "3".into(),
            "--out".into(),
            s(o).into(),
            "--json".into(),
        ]
    };
    let a1 = args(&out("a.csv"));
    let o = run(&a1.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["planner"], "diffusion");
    assert_eq!(j["lengths"].as_array().unwrap().len(), 2);
    let a2 = args(&out("b.csv"));
    let o = run(&a2.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let (ta, tb) = (std::fs::read(out("a.csv")).unwrap(), std::fs::read(out("b.csv")).unwrap());
    assert_eq!(ta, tb, "same seed, same adapter: same bytes");
    let set = diffippo_gpu::trajectory::TrajectorySet::read_csv(&out("a.csv")).unwrap();
    assert_eq!(set.trajectories.len(), 2);
    assert!(set.trajectories.iter().all(|t| t.poses.len() == 16));
    // the starts are the seeded random starts of the classical planners (upper-left quarter)
    let starts = diffippo_gpu::planner::random_starts(40, 40, 2, 3);
    for (t, st) in set.trajectories.iter().zip(&starts) {
        assert!((t.poses[0].x - st.x).abs() < 1e-3 && (t.poses[0].y - st.y).abs() < 1e-3);
    }
}

#[test]
fn bad_weights_are_refused_naming_the_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let b = belief(dir.path());
    let out = dir.path().join("t.csv");
    let plan = |w: &Path| {
        run(&["plan", "--planner", "diffusion", "--weights", s(w), "--belief", s(&b), "--k", "1", "--out", s(&out)])
    };
    // --random-weights plans, and warns that its plans are meaningless
    if common::gpu().is_some() {
        let o = run(&["plan", "--planner", "diffusion", "--random-weights", "--belief", s(&b), "--k", "1"]
            .into_iter()
            .chain(["--horizon", "16", "--sampler", "ddim", "--steps", "1", "--out", s(&out)])
            .collect::<Vec<_>>());
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stderr(&o).contains("meaningless"), "{}", stderr(&o));
        std::fs::remove_file(&out).unwrap();
    }
    let base = Weights::random(&UnetConfig::tiny(), 1).unwrap();
    type Edit = Box<dyn Fn(&mut Weights)>;
    let cases: Vec<(&str, Edit)> = vec![
        (
            "mid_attn.fn.fn.to_out.bias",
            Box::new(|w: &mut Weights| {
                w.tensors.remove("mid_attn.fn.fn.to_out.bias");
            }),
        ),
        (
            "downs.9.extra.weight",
            Box::new(|w: &mut Weights| {
                let t = w.tensors["final.1.bias"].clone();
                w.tensors.insert("downs.9.extra.weight".into(), t);
            }),
        ),
        (
            "ups.0.3.conv.weight",
            Box::new(|w: &mut Weights| {
                let t = w.tensors.get_mut("ups.0.3.conv.weight").unwrap();
                t.shape = vec![t.shape[0], t.shape[1] * t.shape[2]];
            }),
        ),
    ];
    for (name, edit) in cases {
        let mut w = base.clone();
        edit(&mut w);
        let p = dir.path().join("bad.safetensors");
        std::fs::write(&p, w.to_bytes(false).unwrap()).unwrap();
        let o = plan(&p);
        assert_eq!(o.status.code(), Some(2), "{name}: {}", stderr(&o));
        assert!(stderr(&o).contains(name), "error should name {name}: {}", stderr(&o));
        assert!(stderr(&o).contains("bad.safetensors"), "error should name the file: {}", stderr(&o));
        assert!(!out.exists(), "no partial output");
    }
    let junk = dir.path().join("junk.safetensors");
    std::fs::write(&junk, b"not a safetensors file").unwrap();
    let o = plan(&junk);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn unknown_kernel_choices_in_the_environment_are_refused() {
    let Some(_ctx) = common::gpu() else { return };
    let dir = tempfile::tempdir().unwrap();
    let (w, _) = tiny_weights(dir.path(), false);
    let b = belief(dir.path());
    let out = dir.path().join("t.csv");
    for (var, value) in [("DIFFIPPO_WINOGRAD", "sideways"), ("DIFFIPPO_GEMM", "fast")] {
        let o = Command::new(env!("CARGO_BIN_EXE_diffippo-gpu"))
            .env_remove("DIFFIPPO_ADAPTER")
            .env(var, value)
            .args(["plan", "--planner", "diffusion", "--weights", s(&w), "--belief", s(&b), "--k", "1"])
            .args(["--horizon", "16", "--seed", "1", "--out", s(&out)])
            .output()
            .expect("binary runs");
        assert_eq!(o.status.code(), Some(2), "{var}={value}: {}", stderr(&o));
        assert!(stderr(&o).contains(var) && stderr(&o).contains(value), "{}", stderr(&o));
        assert!(!out.exists(), "no partial output");
    }
}

#[test]
fn denoise_matches_the_candle_reference_for_f32_and_f16_weights() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let b = belief(dir.path());
    let (bt, t) = (2usize, 16usize);
    let x: Vec<f32> = (0..bt * t * 4).map(|i| ((i * 37 % 29) as f32 / 14.0) - 1.0).collect();
    let sample = dir.path().join("x.npy");
    diffippo_gpu::io::npy::write_npy_f32(&sample, &[bt as u64, t as u64, 4], &x).unwrap();
    for f16 in [false, true] {
        let (wp, _) = tiny_weights(dir.path(), f16);
        let eps = dir.path().join("eps.npy");
        let o = run(&[
            "denoise",
            "--weights",
            s(&wp),
            "--belief",
            s(&b),
            "--sample",
            s(&sample),
            "--step",
            "40",
            "--out",
            s(&eps),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let (shape, got) = diffippo_gpu::io::npy::read_npy(&eps, "eps").unwrap();
        assert_eq!(shape, vec![bt, t, 4]);
        // the reference loads the same file (f16 rounded the same way)
        let w = Weights::load(&wp).unwrap();
        let r = diffippo_gpu::model::unet::candle::CandleUnet::new(&w).unwrap();
        let bm = diffippo_gpu::map::BeliefMap::load(&b).unwrap();
        let want = r.forward(&x, bt, t, 40.0, &bm.weights(), 40, 40).unwrap();
        let g: Vec<f64> = got.iter().map(|&v| v as f64).collect();
        let wv: Vec<f64> = want.iter().map(|&v| v as f64).collect();
        common::assert_close(if f16 { "denoise f16" } else { "denoise f32" }, &g, &wv, 1e-4, 1e-4);
    }
    // a sample of the wrong shape names the file
    let bad = dir.path().join("bad.npy");
    diffippo_gpu::io::npy::write_npy_f32(&bad, &[2, 16, 3], &vec![0.0; 96]).unwrap();
    let (wp, _) = tiny_weights(dir.path(), false);
    let eps = dir.path().join("eps2.npy");
    let o =
        run(&["denoise", "--weights", s(&wp), "--belief", s(&b), "--sample", s(&bad), "--step", "1", "--out", s(&eps)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("bad.npy"), "{}", stderr(&o));
    assert!(!eps.exists());
}

#[test]
fn benchmark_runs_the_diffusion_planner_and_benches_smoke() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (w, _) = tiny_weights(dir.path(), false);
    let ds = dir.path().join("ds");
    let o = run(&["dataset", "--kind", "gaussians", "--count", "2", "--size", "32", "--seed", "4", "--out", s(&ds)]);
    assert!(o.status.success(), "{}", stderr(&o));
    // the arguments of every benchmark run here
    let common =
        ["--dataset", s(&ds), "--k", "1,2", "--weights", s(&w), "--horizon", "16", "--sampler", "ddim", "--steps", "4"];
    let rep = dir.path().join("rep");
    let o = run(&[&["benchmark", "--planners", "diffusion,lawnmower"][..], &common, &["--out", s(&rep)]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(rep.join("per_map.csv")).unwrap();
    assert_eq!(csv.lines().filter(|l| l.contains(",diffusion,")).count(), 4, "{csv}");
    // one sampler for both maps (they take turns) plans the same as the default two side by
    // side; none is refused
    let base = [&["benchmark", "--planners", "diffusion", "--json"][..], &common].concat();
    let one = dir.path().join("one");
    let o = run(&[&base[..], &["--samplers", "1", "--out", s(&one)]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let p_dets = |csv: &str| -> Vec<String> {
        let mut r = csv::Reader::from_reader(csv.as_bytes());
        let h = r.headers().unwrap().clone();
        let [map, planner, k, p] = ["map", "planner", "k", "p_det"].map(|c| h.iter().position(|x| x == c).unwrap());
        let mut v: Vec<String> = r
            .records()
            .map(|x| x.unwrap())
            .filter(|x| &x[planner] == "diffusion")
            .map(|x| format!("{} {} {}", &x[map], &x[k], &x[p]))
            .collect();
        v.sort();
        v
    };
    assert_eq!(p_dets(&std::fs::read_to_string(one.join("per_map.csv")).unwrap()), p_dets(&csv));
    let o = run(&[&base[..], &["--samplers", "0", "--out", s(&dir.path().join("none"))]].concat());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--samplers"), "{}", stderr(&o));
    let o = run(&[
        "bench",
        "unet",
        "--tiny",
        "--k",
        "2",
        "--horizon",
        "16",
        "--size",
        "32",
        "--repeats",
        "1",
        "--cpu-repeats",
        "1",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(j["rows"][0]["gpu_step_ms"].as_f64().unwrap() > 0.0);
    assert!(j["rows"][0]["cpu_step_ms"].as_f64().unwrap() > 0.0);
    // the first encoding and step, timed on their own: an encoding and a step at least
    let first = j["rows"][0]["gpu_first_ms"].as_f64().unwrap();
    assert!(first > 0.0, "{}", j["rows"][0]);
    // the process CPU time of the GPU step (getrusage): there on Unix, and a submit and wait
    // cost the host some time even on a real GPU
    #[cfg(unix)]
    assert!(j["rows"][0]["gpu_step_cpu_ms"].as_f64().unwrap() > 0.0, "{}", j["rows"][0]);
    let o =
        run(&["bench", "plan", "--tiny", "--k", "2", "--horizon", "16", "--size", "32", "--cpu-steps", "2", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = j["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["steps"], 150);
    assert_eq!(rows[0]["guided_steps"], 30);
    assert_eq!(rows[1]["steps"], 25);
    assert_eq!(rows[0]["cpu_extrapolated"], true);
    // 150 steps of host work at least: the plan's process CPU time cannot be zero
    #[cfg(unix)]
    assert!(rows[0]["gpu_plan_cpu_s"].as_f64().unwrap() > 0.0, "{}", rows[0]);
}

#[test]
fn bench_unet_against_times_a_second_network_in_pairs() {
    if common::gpu().is_none() {
        return;
    }
    let spec = "winograd=never,subgroups=off,repeat=Gemm+GemmSg";
    let args = ["bench", "unet", "--tiny", "--k", "2", "--horizon", "16", "--size", "32", "--repeats", "3"];
    let o = run(&[&args[..], &["--cpu-repeats", "1", "--against", spec, "--json"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let b = &j["rows"][0]["against"];
    assert_eq!(b["config"], spec);
    assert_eq!(b["pairs"], 3);
    let f = |k: &str| b[k].as_f64().unwrap_or_else(|| panic!("{k} in {b}"));
    assert!(f("base_step_ms") > 0.0 && f("gpu_step_ms") > 0.0, "{b}");
    assert!(f("paired_ratio_q1") <= f("paired_ratio") && f("paired_ratio") <= f("paired_ratio_q3"), "{b}");
    // without --against there is no second network
    let o = run(&[&args[..], &["--cpu-repeats", "1", "--json"]].concat());
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(j["rows"][0]["against"].is_null(), "{}", j["rows"][0]);
    // a bad choice fails before any work, naming the flag and what it takes
    for (bad, says) in
        [("winograd=f5", "f4"), ("repeat=Gemm+Nope", "GemmSg"), ("speed=11", "unknown key"), ("f4", "KEY=VALUE")]
    {
        let o = run(&[&args[..], &["--against", bad]].concat());
        assert_eq!(o.status.code(), Some(2), "{bad}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains("--against") && e.contains(says), "{bad}: {e}");
        assert!(o.stdout.is_empty(), "{bad}");
    }
}

#[test]
fn bench_gemm_matches_candle_and_refuses_bad_shapes() {
    if common::gpu().is_none() {
        return;
    }
    // shapes that are not multiples of the GEMM's 4 x 4 blocks or of its 32-row subgroups
    let o = run(&["bench", "gemm", "--shapes", "37x19x45,5x64x3", "--repeats", "1", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = j["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(
        (rows[0]["rows"].as_u64(), rows[0]["inputs"].as_u64(), rows[0]["outputs"].as_u64()),
        (Some(37), Some(19), Some(45))
    );
    for r in rows {
        assert!(r["gpu_ms"].as_f64().unwrap() > 0.0 && r["cpu_ms"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["max_rel_diff"].as_f64().unwrap() < 1e-5, "GPU and candle disagree: {r}");
    }
    for bad in ["3x4", "0x4x4", "8xax8"] {
        let o = run(&["bench", "gemm", "--shapes", bad]);
        assert_eq!(o.status.code(), Some(2), "{bad}: {}", stderr(&o));
        assert!(stderr(&o).contains("--shapes"), "{bad}: {}", stderr(&o));
    }
}

/// `--total-budget` caps each diffusion trajectory as it caps the classical planners' paths,
/// and an impossible cap is refused naming the flag.
#[test]
fn diffusion_total_budget_caps_every_trajectory() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (w, _) = tiny_weights(dir.path(), false);
    let b = belief(dir.path());
    let out = dir.path().join("capped.csv");
    let plan = |extra: &[&str]| {
        let mut a = vec!["plan", "--planner", "diffusion", "--weights", s(&w), "--belief", s(&b), "--k", "3"];
        a.extend(["--horizon", "16", "--sampler", "ddim", "--steps", "4", "--seed", "2", "--out", s(&out)]);
        // unguided: the guidance sees the capped trajectories, so guided samples would differ
        a.extend(["--guidance-scale", "0"]);
        a.extend(extra);
        run(&a)
    };
    let o = plan(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let free = diffippo_gpu::trajectory::TrajectorySet::read_csv(&out).unwrap();
    let longest = free.trajectories.iter().map(|t| t.path_length()).fold(0.0, f64::max);
    let cap = longest / 3.0;
    let o = plan(&["--total-budget", &format!("{cap}")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let capped = diffippo_gpu::trajectory::TrajectorySet::read_csv(&out).unwrap();
    assert_eq!(capped.trajectories.len(), 3);
    for (t, f) in capped.trajectories.iter().zip(&free.trajectories) {
        assert!(t.path_length() <= cap + 1e-6, "{} > {cap}", t.path_length());
        assert!(
            t.path_length() >= 0.9 * cap.min(f.path_length()),
            "{} cut too short (cap {cap}, uncut {})",
            t.path_length(),
            f.path_length()
        );
        assert_eq!(t.poses[0], f.poses[0], "the start is kept");
    }
    let o = plan(&["--total-budget=-5"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--total-budget"), "{}", stderr(&o));
}

#[test]
fn refinement_polishes_a_diffusion_team_and_keeps_its_starts_and_lengths() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (w, _) = tiny_weights(dir.path(), false);
    let b = belief(dir.path());
    let plan = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut a = vec!["plan", "--planner", "diffusion", "--weights", s(&w), "--belief", s(&b), "--k", "2"];
        a.extend(["--horizon", "16", "--sampler", "ddim", "--steps", "4", "--seed", "3", "--out", s(&out)]);
        a.extend(extra);
        let o = run(&a);
        assert!(o.status.success(), "{}", stderr(&o));
        out
    };
    let raw = plan("raw.csv", &[]);
    let refined = plan("refined.csv", &["--refine", "30"]);
    let (r, f) = (
        diffippo_gpu::trajectory::TrajectorySet::read_csv(&raw).unwrap(),
        diffippo_gpu::trajectory::TrajectorySet::read_csv(&refined).unwrap(),
    );
    assert_eq!(r.trajectories.len(), f.trajectories.len());
    let mut moved = false;
    for (a, b) in r.trajectories.iter().zip(&f.trajectories) {
        assert_eq!(a.poses.len(), b.poses.len());
        assert_eq!((a.poses[0].x, a.poses[0].y), (b.poses[0].x, b.poses[0].y), "the start is kept");
        // refinement keeps each segment's length (where the map's edge does not cut it)
        assert!(b.path_length() <= a.path_length() + 1e-3, "{} > {}", b.path_length(), a.path_length());
        moved |= a.poses.iter().zip(&b.poses).any(|(p, q)| (p.x - q.x).abs() + (p.y - q.y).abs() > 1e-3);
    }
    assert!(moved, "refinement moved nothing");
    let (pr, pf) = (p_det(&b, &raw), p_det(&b, &refined));
    assert!(pf > pr, "refined team P_det {pf} not above the sampled one's {pr}");
}

/// P_det of the union of the trajectories in `t` over belief `b` (the `eval` command).
fn p_det(b: &Path, t: &Path) -> f64 {
    let o = run(&["eval", "--belief", s(b), "--trajectories", s(t), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    j["union"]["p_det"].as_f64().unwrap()
}

#[test]
fn the_shipped_planner_matches_its_manifest_and_beats_the_lawnmower() {
    use diffippo_gpu::model::unet::{SHIPPED_BYTES, SHIPPED_FILE};
    use sha2::Digest;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let bytes = std::fs::read(root.join(SHIPPED_FILE)).unwrap();
    assert!(bytes == SHIPPED_BYTES, "the binary embeds the file in weights/");
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("weights/manifest.json")).unwrap()).unwrap();
    let entry = manifest["files"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["file"] == "planner-small.safetensors")
        .expect("the manifest lists the planner");
    let digest: String = sha2::Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(entry["sha256"].as_str().unwrap(), digest);
    assert_eq!(entry["bytes"].as_u64().unwrap(), bytes.len() as u64);
    let w = Weights::shipped().unwrap();
    assert_eq!(w.config, UnetConfig::small(), "the shipped planner is `train --config small`");
    assert_eq!(entry["parameters"].as_u64().unwrap(), w.n_params() as u64);
    if common::gpu().is_none() {
        return;
    }
    // fixed maps of seeds none of the training sets uses, one drone from the same start; the
    // lawnmower flies as far as the diffusion plan may
    let dir = tempfile::tempdir().unwrap();
    let b = dir.path().join("blobs.npy");
    let (d, l) = (dir.path().join("d.csv"), dir.path().join("l.csv"));
    let plan = |planner: &str, extra: &[&str], out: &Path| {
        let mut args = vec!["plan", "--planner", planner, "--belief", s(&b), "--k", "1", "--start", "40,40,0"];
        args.extend(extra);
        args.extend(["--out", s(out)]);
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        o
    };
    // five fixed maps, so that the margin does not hang on one map and one draw
    let (mut pd, mut pl) = (0.0, 0.0);
    for seed in 9001..9006u64 {
        diffippo_gpu::dataset::generate(diffippo_gpu::dataset::Kind::Mixed, 256, seed).0.save(&b).unwrap();
        let o = plan("diffusion", &["--seed", "1", "--total-budget", "850"], &d);
        assert!(stderr(&o).contains("shipped"), "{}", stderr(&o));
        plan("lawnmower", &["--budget", "850"], &l);
        let (a, c) = (p_det(&b, &d), p_det(&b, &l));
        eprintln!("map of seed {seed}: P_det diffusion {a:.4}, lawnmower {c:.4}");
        (pd, pl) = (pd + a / 5.0, pl + c / 5.0);
    }
    eprintln!("P_det over the five maps: shipped diffusion planner {pd:.4}, lawnmower {pl:.4}");
    assert!(pd > pl, "the shipped planner ({pd}) does not beat the lawnmower ({pl})");
}

/// Issue 28 point 5: diffusion inputs past the adapter's limits exit 2 naming the flag or
/// the file (they exited 4 with a bare "GPU error: Validation Error"): a horizon past the
/// bound, a map or a batch whose buffers pass one binding, a weight file declaring 1e6
/// diffusion steps. The context stays usable after a refusal.
#[test]
fn diffusion_inputs_past_the_adapters_limits_are_refused_naming_the_flag() {
    let Some(ctx) = common::gpu() else { return };
    let d = tempfile::tempdir().unwrap();
    let b = belief(d.path());
    let out = d.path().join("p.csv");
    let plan = |extra: &[&str]| {
        let mut a = vec!["plan", "--planner", "diffusion", "--sampler", "ddim", "--steps", "2", "--out", s(&out)];
        a.extend_from_slice(extra);
        run(&a)
    };
    let o = plan(&["--random-weights", "--belief", s(&b), "--horizon", "1048576"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--horizon") && stderr(&o).contains("16384"), "{}", stderr(&o));
    for n in ["0", "1025"] {
        let o = plan(&["--random-weights", "--belief", s(&b), "--candidates", n]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("--candidates") && stderr(&o).contains("1..=1024"), "{}", stderr(&o));
    }
    // the paper network's belief encoder on a 2048 x 2048 map needs 288 MiB of im2col and
    // 64 trajectories of 16384 poses a 256 MiB activation: past lavapipe's 128 MiB binding
    let side = 2048;
    let big = d.path().join("big.npy");
    diffippo_gpu::belief::synthetic::gaussians(side, side, 3, 2).save(&big).unwrap();
    let binding = ctx.max_binding();
    if binding < 288 << 20 {
        let o = plan(&["--random-weights", "--belief", s(&big)]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("--belief: a 2048 x 2048 map needs a"), "{}", stderr(&o));
    }
    if binding < 256 << 20 {
        let o = plan(&["--random-weights", "--belief", s(&b), "--horizon", "16384", "--k", "64"]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("--horizon: 64 trajectories of 16384 poses"), "{}", stderr(&o));
    }
    assert!(!out.exists());
    // a weight file whose metadata declares a million diffusion steps
    let (w, _) = tiny_weights(d.path(), false);
    let bytes = std::fs::read(&w).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    header["__metadata__"]["n_timesteps"] = serde_json::json!("1000000");
    let mut text = serde_json::to_string(&header).unwrap();
    while text.len() % 8 != 0 {
        text.push(' ');
    }
    let mut edited = (text.len() as u64).to_le_bytes().to_vec();
    edited.extend_from_slice(text.as_bytes());
    edited.extend_from_slice(&bytes[8 + n..]);
    let bad = d.path().join("million.safetensors");
    std::fs::write(&bad, edited).unwrap();
    let o = plan(&["--weights", s(&bad), "--belief", s(&b)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("million.safetensors") && stderr(&o).contains("n_timesteps 1000000"), "{}", stderr(&o));
    // in one process: a refused network leaves the context able to build the next one
    use diffippo_gpu::kernels::nn::NnKernels;
    use diffippo_gpu::model::unet::gpu::GpuUnet;
    let kernels = NnKernels::new(&ctx).unwrap();
    let paper = Weights::random(&UnetConfig::default(), 1).unwrap();
    if binding < 288 << 20 {
        let e = GpuUnet::new(&ctx, &kernels, &paper, 1, 144, side, side).err().expect("refused");
        assert!(e.to_string().contains("belief"), "{e}");
    }
    GpuUnet::new(&ctx, &kernels, &paper, 1, 144, 64, 64).unwrap();
    ctx.check().unwrap();
}
