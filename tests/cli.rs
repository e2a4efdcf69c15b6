//! The binary end to end: JSON shape, exit codes, no partial output on bad input.

mod common;

use std::path::Path;
use std::process::{Command, Output};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_diffippo-gpu"));
    c.env_remove("DIFFIPPO_ADAPTER");
    c
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Writes a demo scene (belief.npy, trajectories.csv) into `dir` with the CPU twin.
fn demo(dir: &Path) {
    let o = run(&["demo", "--cpu", "--size", "64", "--k", "2", "--out", dir.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn eval_json_has_the_documented_shape_and_gpu_matches_cpu() {
    let dir = tempfile::tempdir().unwrap();
    demo(dir.path());
    let b = dir.path().join("belief.npy");
    let t = dir.path().join("trajectories.csv");
    let args =
        ["eval", "--belief", b.to_str().unwrap(), "--trajectories", t.to_str().unwrap(), "--json", "--r-max", "20"];
    let cpu = run(&[&args[..], &["--cpu"]].concat());
    assert!(cpu.status.success(), "{}", stderr(&cpu));
    let j: serde_json::Value = serde_json::from_slice(&cpu.stdout).unwrap();
    assert_eq!(j["sensor"]["r_max"], 20.0);
    assert_eq!(j["sensor"]["fov_deg"], 60.0);
    assert_eq!(j["sensor"]["k_r"], 1.0);
    assert_eq!(j["sensor"]["k_theta"], 5.0);
    let per = j["per_trajectory"].as_array().unwrap();
    assert_eq!(per.len(), 2);
    assert_eq!(per[0]["traj"], 0);
    assert_eq!(per[1]["traj"], 1);
    for p in per {
        for key in ["p_det", "path_length", "coverage", "efficiency"] {
            assert!(p[key].as_f64().is_some(), "per_trajectory.{key} missing in {p}");
        }
        let (pd, len) = (p["p_det"].as_f64().unwrap(), p["path_length"].as_f64().unwrap());
        assert!((p["efficiency"].as_f64().unwrap() - pd / len).abs() < 1e-12);
    }
    let u = &j["union"];
    for key in ["p_det", "coverage", "v_total", "v_redundant", "redundancy"] {
        assert!(u[key].as_f64().is_some(), "union.{key} missing");
    }
    let sum_p: f64 = per.iter().map(|p| p["p_det"].as_f64().unwrap()).sum();
    assert!(u["p_det"].as_f64().unwrap() <= sum_p + 1e-9, "union cannot exceed the sum");
    let r = u["redundancy"].as_f64().unwrap();
    assert!((u["v_redundant"].as_f64().unwrap() / u["v_total"].as_f64().unwrap() - r).abs() < 1e-12);

    if common::gpu().is_none() {
        return;
    }
    let gpu = run(&args);
    assert!(gpu.status.success(), "{}", stderr(&gpu));
    let g: serde_json::Value = serde_json::from_slice(&gpu.stdout).unwrap();
    for (a, b) in [
        (&g["union"]["p_det"], &u["p_det"]),
        (&g["union"]["coverage"], &u["coverage"]),
        (&g["per_trajectory"][1]["p_det"], &per[1]["p_det"]),
    ] {
        let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
        assert!((a - b).abs() < 1e-4, "GPU {a} vs CPU {b}");
    }
    // the table form
    let table = run(&[&args[..5], &["--cpu"]].concat());
    let s = String::from_utf8_lossy(&table.stdout);
    assert!(s.contains("P_det") && s.contains("redundancy"), "{s}");
}

#[test]
fn bad_inputs_exit_2_and_leave_no_output() {
    let dir = tempfile::tempdir().unwrap();
    demo(dir.path());
    let b = dir.path().join("belief.npy");
    let rgb = dir.path().join("rgb.png");
    image::RgbImage::new(8, 8).save(&rgb).unwrap();
    let bad_t = dir.path().join("bad.csv");
    std::fs::write(&bad_t, "traj,t,x,y,theta\n0,0,1,2,0\n0,1,1,inf,0\n").unwrap();
    let out = dir.path().join("r.png");
    let t = dir.path().join("trajectories.csv");
    let (b, t, bad_t, out_s) =
        (b.to_str().unwrap(), t.to_str().unwrap(), bad_t.to_str().unwrap(), out.to_str().unwrap());
    fn cat<'a>(head: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
        [head, extra].concat()
    }
    let eval = ["eval", "--cpu", "--belief", b, "--trajectories"];
    let render = ["render", "--cpu", "--belief", b, "--out", out_s, "--trajectories"];
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["eval", "--cpu", "--belief", rgb.to_str().unwrap(), "--trajectories", t], "rgb.png"),
        (cat(&render, &[bad_t]), "bad.csv: line 3"),
        (cat(&render, &[t, "--rho", "1.5"]), "--rho"),
        (cat(&eval, &[t, "--k-theta", "0"]), "--k-theta"),
        (cat(&render, &[t, "--image", "nope.png"]), "nope.png"),
    ];
    for (args, want) in cases {
        let o = run(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(want), "{args:?}: {}", stderr(&o));
        assert!(!out.exists(), "{args:?} left {}", out.display());
    }
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

#[test]
fn render_writes_a_png_of_three_panels() {
    let dir = tempfile::tempdir().unwrap();
    demo(dir.path());
    let out = dir.path().join("r.png");
    let o = run(&[
        "render",
        "--cpu",
        "--belief",
        dir.path().join("belief.png").to_str().unwrap(),
        "--trajectories",
        dir.path().join("trajectories.csv").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let img = image::open(&out).unwrap();
    assert!(img.width() > 3 * img.height() / 2, "three panels side by side: {}x{}", img.width(), img.height());
}

#[test]
fn unknown_adapter_and_no_adapter_have_their_own_exit_code() {
    if common::gpu().is_some() {
        // info lists adapters even when the filter matches none; eval must refuse it
        let dir = tempfile::tempdir().unwrap();
        demo(dir.path());
        let o = run(&[
            "eval",
            "--adapter",
            "no-such-gpu-xyz",
            "--belief",
            dir.path().join("belief.npy").to_str().unwrap(),
            "--trajectories",
            dir.path().join("trajectories.csv").to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
        assert!(stderr(&o).contains("no adapter matches"), "{}", stderr(&o));
    }
    // Hide every Vulkan driver: the error must say which package provides a software one.
    let o = bin()
        .args(["info"])
        .env("VK_ICD_FILENAMES", "/nonexistent.json")
        .env("VK_DRIVER_FILES", "/nonexistent.json")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(stderr(&o).contains("mesa-vulkan-drivers"), "{}", stderr(&o));
}

#[test]
fn info_lists_adapters_with_limits() {
    if common::gpu().is_none() {
        return;
    }
    let o = run(&["info", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let list = j.as_array().unwrap();
    assert!(!list.is_empty());
    assert_eq!(list.iter().filter(|a| a["chosen"] == true).count(), 1);
    assert!(list[0]["max_storage_buffer_binding_size"].as_u64().unwrap() > 0);
    assert!(list[0]["backend"].as_str().is_some());
}

#[test]
fn llvmpipe_gets_two_threads_a_cpu_unless_lp_num_threads_is_set() {
    let Some(_ctx) = common::gpu() else { return };
    let label = |env: Option<&str>| {
        let mut c = bin();
        c.env_remove("LP_NUM_THREADS");
        if let Some(n) = env {
            c.env("LP_NUM_THREADS", n);
        }
        let o = c.args(["bench", "gemm", "--shapes", "8x8x8", "--repeats", "1", "--json"]).output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        j["adapter"].as_str().unwrap().to_string()
    };
    let default = label(None);
    if !default.contains("llvmpipe") {
        assert!(!default.contains("LP_NUM_THREADS"), "{default}");
        return;
    }
    let cpus = std::thread::available_parallelism().unwrap().get();
    if cpus > 1 {
        assert!(default.contains(&format!("LP_NUM_THREADS={})", 2 * cpus)), "{default}");
    }
    let set = label(Some("3"));
    assert!(set.contains("LP_NUM_THREADS=3)"), "the user's value wins: {set}");
}

/// `bench train` runs training steps without any GPU and reports them; bad sizes exit 2.
#[test]
fn bench_train_reports_a_step_and_refuses_bad_sizes() {
    let o = run(&[
        "bench",
        "train",
        "--config",
        "tiny",
        "--batch",
        "2",
        "--horizon",
        "16",
        "--size",
        "32",
        "--steps",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["batch"], 2);
    assert!(j["ms_per_sample"].as_f64().unwrap() > 0.0 && j["final_loss"].as_f64().unwrap().is_finite(), "{j}");
    let o = run(&["bench", "train", "--config", "tiny", "--horizon", "12"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn completions_and_man_pages_come_from_the_clap_definitions() {
    for shell in ["bash", "zsh", "fish"] {
        let o = run(&["completions", shell]);
        assert!(o.status.success(), "{}", stderr(&o));
        let s = String::from_utf8_lossy(&o.stdout);
        assert!(s.contains("train-clip") && s.contains("total-budget"), "{shell} completion lacks commands or flags");
    }
    assert_eq!(run(&["completions", "tcsh"]).status.code(), Some(2));
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("man1");
    let o = run(&["man", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let top = std::fs::read_to_string(out.join("diffippo-gpu.1")).unwrap();
    assert!(top.starts_with(".ie") || top.contains(".TH"), "a roff page");
    let plan = std::fs::read_to_string(out.join("diffippo-gpu-plan.1")).unwrap();
    assert!(plan.contains("total\\-budget"), "plan's page documents its flags");
    assert!(std::fs::read_dir(&out).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().starts_with('.')));
}

#[test]
fn logs_carry_no_colour_codes_in_a_pipe() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(&["world", "--size-m", "100", "--belief-size", "0", "--out", dir.path().join("w").to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("world written"), "{e}");
    assert!(!e.contains('\u{1b}'), "ANSI escapes in a pipe: {e:?}");
}

#[test]
fn dataset_render_and_benchmark_report_as_json_and_the_old_flag_names_still_work() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    // --size and --k are the old names of --belief-size and --drones
    let o =
        run(&["dataset", "--kind", "blobs", "--count", "2", "--size", "32", "--out", ds.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((j["maps"].as_u64(), j["made"].as_u64()), (Some(2), Some(2)), "{j}");
    let out = dir.path().join("bench");
    let o = run(&[
        "benchmark",
        "--dataset",
        ds.to_str().unwrap(),
        "--planners",
        "lawnmower",
        "--k",
        "1,2",
        "--budget",
        "60",
        "--cpu",
        "--out",
        out.to_str().unwrap(),
        "--json",
        "--format",
        "svg",
        "--plot-scale",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // the plots in the one format asked for, at twice the size
    assert!(!out.join("detection_vs_k.png").exists());
    let svg = std::fs::read_to_string(out.join("detection_vs_k.svg")).unwrap();
    assert!(svg.starts_with("<svg width=\"1440\" height=\"960\""), "{}", &svg[..80]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = j["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4, "2 maps x 2 team sizes: {j}");
    assert!(rows.iter().all(|r| r["p_det"].as_f64().is_some_and(|p| (0.0..=1.0).contains(&p))));
    assert!(rows.iter().all(|r| r["planner"] == "lawnmower"), "{j}");
    // refined rows are named so: a merge with the plain planner's keeps both
    let refined = dir.path().join("refined");
    let o = run(&[
        "benchmark",
        "--dataset",
        ds.to_str().unwrap(),
        "--planners",
        "lawnmower",
        "--budget",
        "60",
        "--refine",
        "2",
        "--refine-cpu",
        "--cpu",
        "--out",
        refined.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(j["rows"].as_array().unwrap().iter().all(|r| r["planner"] == "lawnmower+refine"), "{j}");
    let merged = dir.path().join("merged");
    let o = run(&[
        "benchmark-merge",
        "--from",
        out.to_str().unwrap(),
        refined.to_str().unwrap(),
        "--out",
        merged.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report = std::fs::read_to_string(merged.join("report.md")).unwrap();
    assert!(report.contains("| lawnmower |") && report.contains("| lawnmower+refine |"), "{report}");
    demo(dir.path());
    let png = dir.path().join("r.png");
    let o = run(&[
        "render",
        "--belief",
        dir.path().join("belief.npy").to_str().unwrap(),
        "--trajectories",
        dir.path().join("trajectories.csv").to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
        "--cpu",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["trajectories"].as_u64(), Some(2));
    assert!(j["union_p_det"].as_f64().is_some_and(|p| p > 0.0 && p <= 1.0), "{j}");
    assert!(png.exists());
}

#[test]
fn plan_takes_the_sensor_budgets_and_home_in_metres_where_the_grid_has_a_scale() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("w");
    let o = run(&["world", "--seed", "3", "--size-m", "200", "--belief-size", "100", "--out", w.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let belief = w.join("belief_buildings.npy");
    let out = dir.path().join("t.csv");
    let args = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> =
            ["plan", "--planner", "lawnmower", "--belief", belief.to_str().unwrap(), "--drones", "2"]
                .iter()
                .map(|s| s.to_string())
                .collect();
        v.extend(["--out".to_string(), out.to_str().unwrap().to_string(), "--json".to_string()]);
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let go = |extra: &[&str]| bin().args(args(extra)).output().unwrap();
    // 2 m cells: 50 m of range is 25 px; home (21, 179) m is cell (10, 10)
    let o = go(&["--world", w.to_str().unwrap(), "--range-m", "50", "--total-budget-m", "300", "--home", "21,179"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["scale"]["metres_per_px"], 2.0);
    assert_eq!(j["sensor_r_max_px"], 25.0);
    let lm: Vec<f64> = j["lengths_m"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!(lm.iter().all(|&l| l > 200.0 && l <= 300.0 + 1e-6), "{lm:?}");
    let t = diffippo_gpu::trajectory::TrajectorySet::read_csv(&out).unwrap();
    for tr in &t.trajectories {
        assert!((tr.poses[0].x - 10.0).abs() < 1e-9 && (tr.poses[0].y - 10.0).abs() < 1e-9);
    }
    // --flight-time at --speed is the same cap
    let o = go(&["--metres-per-px", "2", "--flight-time", "60", "--speed", "5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(j["lengths_m"].as_array().unwrap().iter().all(|l| l.as_f64().unwrap() <= 300.0 + 1e-6), "{j}");
    std::fs::remove_file(&out).unwrap();
    // metres without a scale: refused, naming the flag, nothing written
    for (flag, v) in [("--range-m", "50"), ("--budget-m", "100"), ("--home", "1,2")] {
        let o = go(&[flag, v]);
        assert_eq!(o.status.code(), Some(2), "{flag}");
        assert!(stderr(&o).contains(flag) && stderr(&o).contains("scale"), "{flag}: {}", stderr(&o));
        assert!(!out.exists());
    }
}

#[test]
fn simulate_and_render_read_the_grid_scale_from_the_world() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("w");
    let o = run(&["world", "--seed", "5", "--size-m", "200", "--belief-size", "100", "--out", w.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let plan = dir.path().join("plan.csv");
    std::fs::write(&plan, "traj,t,x,y,theta\n0,0,10,10,0\n0,1,20,10,0\n").unwrap();
    let flown = dir.path().join("flown.csv");
    let o = run(&[
        "simulate",
        "--trajectories",
        plan.to_str().unwrap(),
        "--world",
        w.to_str().unwrap(),
        "--belief-size",
        "100",
        "--altitude",
        "10",
        "--out",
        flown.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // 2 m cells; the first cell's centre is 1 m in from the west and north edges
    assert_eq!(j["metres_per_px"], 2.0);
    assert_eq!((j["origin"][0].as_f64(), j["origin"][1].as_f64()), (Some(1.0), Some(199.0)), "{j}");
    let png = dir.path().join("r.png");
    let o = run(&[
        "render",
        "--belief",
        w.join("belief_buildings.npy").to_str().unwrap(),
        "--trajectories",
        plan.to_str().unwrap(),
        "--flown",
        flown.to_str().unwrap(),
        "--world",
        w.to_str().unwrap(),
        "--image",
        w.join("rgb.png").to_str().unwrap(),
        "--cpu",
        "--out",
        png.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let img = image::open(&png).unwrap();
    assert!(img.width() > 3 * 256, "the 200 px image is shown at panels of at least 256 px");
    let o = run(&["simulate", "--trajectories", plan.to_str().unwrap(), "--out", flown.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--world"), "{}", stderr(&o));
}

#[test]
fn small_faults_get_one_clear_error_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let img = dir.path().join("x.png");
    image::RgbImage::new(300, 300).save(&img).unwrap();
    let b = dir.path().join("b.npy");
    diffippo_gpu::belief::synthetic::gaussians(32, 32, 2, 1).save(&b).unwrap();
    let out = dir.path().join("out");
    let o_s = out.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["belief", "--image", img.to_str().unwrap(), "--template", "nothing here", "--out", o_s], "--template"),
        (
            vec![
                "plan",
                "--planner",
                "diffusion",
                "--belief",
                b.to_str().unwrap(),
                "--sampler",
                "ddim",
                "--steps",
                "1000",
                "--out",
                o_s,
            ],
            "--steps",
        ),
        (vec!["dataset", "--kind", "blobs", "--count", "1", "--expert", "diffusion", "--out", o_s], "classical"),
        (vec!["world", "--belief-size", "1", "--out", o_s], "--belief-size"),
    ];
    for (args, want) in cases {
        let o = run(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(want), "{args:?}: {}", stderr(&o));
        assert!(!out.exists(), "{args:?} wrote output");
    }
    let o = run(&["eval", "--cpu", "--belief", "/no/such.npy", "--trajectories", "/no/t.csv"]);
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(stderr(&o).matches("No such file or directory").count(), 1, "the cause once: {}", stderr(&o));
}

#[test]
fn an_interrupt_leaves_no_temporary_file_and_exits_130() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let mut child = bin()
        .args(["dataset", "--kind", "gaussians", "--count", "100000", "--belief-size", "128", "--out"])
        .arg(&out)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // wait until maps are being written, then interrupt
    let t0 = std::time::Instant::now();
    while t0.elapsed().as_secs() < 20 && std::fs::read_dir(out.join("maps")).map_or(0, |d| d.count()) < 3 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let st = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(st.success());
    let code = child.wait().unwrap().code();
    assert_eq!(code, Some(130));
    let mut left = Vec::new();
    for d in [out.clone(), out.join("maps"), out.join("previews")] {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let n = e.file_name().to_string_lossy().to_string();
            if n.starts_with(".tmp") {
                left.push(n);
            }
        }
    }
    assert!(left.is_empty(), "temporary files left: {left:?}");
}

#[test]
fn render_simulate_and_denoise_check_out_before_computing() {
    let dir = tempfile::tempdir().unwrap();
    demo(dir.path());
    let b = dir.path().join("belief.npy");
    let t = dir.path().join("trajectories.csv");
    let nowhere = dir.path().join("no/such/dir/x.png");
    let folder = dir.path().to_str().unwrap().to_string();
    for out in [nowhere.to_str().unwrap().to_string(), folder] {
        for args in [
            vec!["render", "--cpu", "--belief", b.to_str().unwrap(), "--trajectories", t.to_str().unwrap()],
            vec!["simulate", "--trajectories", t.to_str().unwrap(), "--metres-per-px", "1"],
            vec![
                "denoise",
                "--weights",
                "/no/w.safetensors",
                "--belief",
                b.to_str().unwrap(),
                "--sample",
                "/no/x.npy",
                "--step",
                "3",
            ],
        ] {
            let o = run(&[&args[..], &["--out", &out]].concat());
            assert_eq!(o.status.code(), Some(2), "{args:?} --out {out}: {}", stderr(&o));
            assert!(stderr(&o).contains("--out"), "{args:?}: {}", stderr(&o));
        }
    }
}

/// Issue 28 point 4: sizes and counts past what the machine or the adapter can hold exit 2
/// naming the flag and the limit, before anything big is allocated (each of these used to
/// abort on a failed allocation, rc 134, or run for ever).
#[test]
fn oversized_flags_are_refused_naming_the_flag_and_the_limit() {
    let d = tempfile::tempdir().unwrap();
    let belief = d.path().join("b.npy");
    diffippo_gpu::belief::synthetic::gaussians(64, 64, 2, 1).save(&belief).unwrap();
    let b = belief.to_str().unwrap();
    let out = |n: &str| d.path().join(n).to_str().unwrap().to_string();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec!["plan", "--planner", "lawnmower", "--belief", b, "--spacing", "1e-9", "--out", &out("p.csv")]
                .into_iter()
                .map(String::from)
                .collect(),
            "--spacing: ",
        ),
        (
            vec!["belief", "--image", "x.png", "--size", "100000", "--out", &out("bb")]
                .into_iter()
                .map(String::from)
                .collect(),
            "not in 1..=8192",
        ),
        (
            vec!["belief", "--image", "x.png", "--sigma", "1e9", "--out", &out("bc")]
                .into_iter()
                .map(String::from)
                .collect(),
            "'--sigma <SIGMA>': 1000000000 is not in 0..=8192",
        ),
        (
            vec!["belief", "--image", "x.png", "--dense", "200", "--out", &out("bd")]
                .into_iter()
                .map(String::from)
                .collect(),
            "'--dense <DENSE>': 200 is not in 0..=100",
        ),
        (
            vec![
                "dataset",
                "--kind",
                "blobs",
                "--count",
                "1",
                "--expert",
                "greedy",
                "--expert-poses",
                "1000000000",
                "--out",
                &out("ds"),
            ]
            .into_iter()
            .map(String::from)
            .collect(),
            "not in 2..=1048576",
        ),
        (
            vec!["world", "--belief-size", "100000", "--out", &out("w")].into_iter().map(String::from).collect(),
            "not in 0..=8192",
        ),
        (
            vec!["bench", "visibility", "--size", "100000"].into_iter().map(String::from).collect(),
            "--size <SIZE>': 100000 is not in 1..=8192",
        ),
        (vec!["bench", "sim", "--drones", "100000000"].into_iter().map(String::from).collect(), "not in 1..=16777216"),
        (
            vec!["bench", "sim", "--seconds", "1e9"].into_iter().map(String::from).collect(),
            "--seconds: 1000000000 s at --dt 0.002 is 5.00e11 steps",
        ),
        (
            vec!["bench", "gemm", "--shapes", "100000x100000x100000"].into_iter().map(String::from).collect(),
            "--shapes: the 100000x100000x100000 GEMM would need",
        ),
        (
            vec!["run", "--drones", "1,100000", "--out", &out("m")].into_iter().map(String::from).collect(),
            "not in 1..=1024",
        ),
        (
            vec!["run", "--runs", "100000000000", "--out", &out("m")].into_iter().map(String::from).collect(),
            "not in 1..=10000000",
        ),
    ];
    for (args, says) in cases {
        let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        let o = run(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
    }
    let left: Vec<_> = std::fs::read_dir(d.path()).unwrap().flatten().map(|e| e.file_name()).collect();
    assert_eq!(left.len(), 1, "only the belief: {left:?}");
}

/// Issue 28 point 7: a multi-file command's outputs appear together or not at all. `demo`
/// without an adapter (exit 3) writes nothing at all where it used to leave belief.npy,
/// belief.png and trajectories.csv; a world interrupted while it is written leaves neither
/// its files nor a temporary; a successful run into a directory that holds other files
/// keeps them and replaces its own.
#[test]
fn multi_file_outputs_appear_together_or_not_at_all() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("demo");
    let o = bin()
        .args(["demo", "--size", "64", "--k", "2", "--out", out.to_str().unwrap()])
        .env("VK_ICD_FILENAMES", "/nonexistent.json")
        .env("VK_DRIVER_FILES", "/nonexistent.json")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(!out.exists(), "demo without an adapter wrote {:?}", std::fs::read_dir(&out).map(|d| d.count()));
    let names = |p: &Path| -> Vec<String> {
        let mut v: Vec<String> =
            std::fs::read_dir(p).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
        v.sort();
        v
    };
    assert!(names(d.path()).is_empty(), "{:?}", names(d.path()));
    // into a directory with a file of the user's: kept, the outputs beside it
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let o = run(&["demo", "--cpu", "--size", "64", "--k", "2", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        names(&out),
        ["belief.npy", "belief.png", "metrics.json", "notes.txt", "render.png", "trajectories.csv"],
        "demo's files and the user's"
    );
    assert_eq!(std::fs::read_to_string(out.join("notes.txt")).unwrap(), "mine");
    // a big world interrupted midway
    let w = d.path().join("town");
    let mut child = bin()
        .args(["world", "--seed", "5", "--size-m", "8000", "--out", w.to_str().unwrap()])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1000));
    let st = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(st.success());
    let code = child.wait().unwrap().code();
    assert_eq!(code, Some(130), "the world must still be being made after 1 s (make it bigger)");
    assert!(!w.exists(), "an interrupted world left {:?}", names(&w));
    assert_eq!(names(d.path()), ["demo"], "no temporary left");
}

/// Issue 26 point 2: a georeferenced image gives the grid its scale (`--georef`, as `run
/// --image` reads it): a 200 x 100 px PNG of 2 m pixels with a UTM world file under a
/// 100 x 50 cell belief makes 4 m cells, so `--range-m 100` is 25 cells and the scores equal
/// those with `--metres-per-px 4`; a grid that would have non-square cells, an image without
/// a georeference and a world file without a CRS are refused naming the flag.
#[test]
fn a_georeferenced_image_gives_the_grid_its_scale() {
    let d = tempfile::tempdir().unwrap();
    let img = d.path().join("geo.png");
    image::RgbImage::from_fn(200, 100, |x, y| image::Rgb([x as u8, (2 * y) as u8, 90])).save(&img).unwrap();
    std::fs::write(d.path().join("geo.pgw"), "2\n0\n0\n-2\n500001\n5199999\n").unwrap();
    let belief = d.path().join("b.npy");
    diffippo_gpu::belief::synthetic::gaussians(50, 100, 3, 2).save(&belief).unwrap();
    let square = d.path().join("sq.npy");
    diffippo_gpu::belief::synthetic::gaussians(64, 64, 3, 2).save(&square).unwrap();
    let plan = d.path().join("t.csv");
    std::fs::write(&plan, "traj,t,x,y,theta\n0,0,5,5,0\n0,1,30,5,0\n0,2,30,20,1.57\n").unwrap();
    let eval = |b: &Path, extra: &[&str]| {
        let mut a = vec![
            "eval",
            "--belief",
            b.to_str().unwrap(),
            "--trajectories",
            plan.to_str().unwrap(),
            "--range-m",
            "100",
            "--json",
        ];
        a.extend_from_slice(extra);
        run(&a)
    };
    let g = eval(&belief, &["--georef", img.to_str().unwrap(), "--crs", "utm:33n"]);
    assert!(g.status.success(), "{}", stderr(&g));
    let m = eval(&belief, &["--metres-per-px", "4"]);
    assert!(m.status.success(), "{}", stderr(&m));
    let (gj, mj): (serde_json::Value, serde_json::Value) =
        (serde_json::from_slice(&g.stdout).unwrap(), serde_json::from_slice(&m.stdout).unwrap());
    assert_eq!(gj["sensor"]["r_max"], 25.0);
    assert_eq!(gj, mj);
    let o = eval(&square, &["--georef", img.to_str().unwrap(), "--crs", "utm:33n"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("--georef: a 64 x 64 grid over the 200 x 100 px image has non-square cells"),
        "{}",
        stderr(&o)
    );
    let o = eval(&belief, &["--georef", img.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--crs"), "{}", stderr(&o));
    let bare = d.path().join("bare.png");
    std::fs::copy(&img, &bare).unwrap();
    let o = eval(&belief, &["--georef", bare.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--georef") && stderr(&o).contains("no georeference"), "{}", stderr(&o));
}

#[test]
fn a_gpu_command_without_a_runtime_dir_prints_no_driver_noise() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    demo(dir.path());
    let (b, t) = (dir.path().join("belief.npy"), dir.path().join("trajectories.csv"));
    // as on a server or in CI: no XDG_RUNTIME_DIR, where Mesa's Wayland probe complains
    let o = bin()
        .env_remove("XDG_RUNTIME_DIR")
        .args(["eval", "--belief", b.to_str().unwrap(), "--trajectories", t.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("XDG_RUNTIME_DIR"), "driver noise on stderr: {}", stderr(&o));
}
