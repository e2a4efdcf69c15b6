//! Classical planners: budget, map bounds, determinism, teams, and TIGRIS's Bayes update.

use diffippo_gpu::dataset::{generate, Kind};
use diffippo_gpu::planner::{
    path_length, plan_team, random_starts, resample_count, savitzky_golay, tigris, Greedy, Lawnmower, Planner, Tigris,
    TigrisParams,
};
use diffippo_gpu::reference::visibility as twin;
use diffippo_gpu::sensor::Sensor;
use diffippo_gpu::trajectory::Pose;

fn planners() -> Vec<Box<dyn Planner>> {
    vec![
        Box::new(Lawnmower { bbox: false, spacing: 6.0 }),
        Box::new(Lawnmower { bbox: true, spacing: 6.0 }),
        Box::new(Greedy::default()),
        Box::new(Tigris { params: TigrisParams { iterations: 150, replans: 2, ..TigrisParams::default() } }),
    ]
}

#[test]
fn planners_respect_budget_bounds_and_seeds() {
    let (belief, _) = generate(Kind::Mixed, 96, 5);
    let starts = random_starts(96, 96, 3, 9);
    for s in &starts {
        assert!(s.x < 48.0 && s.y < 48.0, "random starts lie in the upper-left quarter: {s:?}");
    }
    for p in planners() {
        let budget = 180.0;
        let a = plan_team(p.as_ref(), &belief, &starts, budget, 6.0, Sensor::default(), 4).unwrap();
        let b = plan_team(p.as_ref(), &belief, &starts, budget, 6.0, Sensor::default(), 4).unwrap();
        assert_eq!(a, b, "{} is not deterministic for a seed", p.name());
        let rounds = if p.name() == "tigris" { 2.0 } else { 1.0 };
        for (t, s) in a.trajectories.iter().zip(&starts) {
            assert!(t.poses.len() >= 2, "{} did not move", p.name());
            assert!(
                t.path_length() <= rounds * budget + 1e-6,
                "{}: {} px over a {budget} px budget",
                p.name(),
                t.path_length()
            );
            assert!(
                (t.poses[0].x - s.x).abs() < 1e-9 && (t.poses[0].y - s.y).abs() < 1e-9,
                "{} must start at the start",
                p.name()
            );
            for q in &t.poses {
                assert!(
                    q.x >= -1e-9 && q.y >= -1e-9 && q.x <= 95.0 + 1e-9 && q.y <= 95.0 + 1e-9,
                    "{} left the map: {q:?}",
                    p.name()
                );
                assert!(q.theta.is_finite());
            }
        }
        let lengths: Vec<f64> = a.trajectories.iter().map(|t| t.path_length()).collect();
        assert!(lengths.iter().all(|&l| l > 20.0), "{}: {lengths:?}", p.name());
    }
}

#[test]
fn informed_planners_beat_doing_nothing_and_teams_spread() {
    let (belief, _) = generate(Kind::Gaussians, 128, 3);
    let starts = vec![Pose::new(10.0, 10.0, 0.0), Pose::new(20.0, 12.0, 0.5)];
    let s = Sensor::default();
    let score = |t: &diffippo_gpu::trajectory::TrajectorySet| {
        let poses: Vec<Vec<Pose>> = t.trajectories.iter().map(|t| t.poses.clone()).collect();
        twin::forward(&belief, &poses, &s).sums
    };
    let tig = Tigris { params: TigrisParams { iterations: 200, replans: 2, ..TigrisParams::default() } };
    let team = plan_team(&tig, &belief, &starts, 300.0, 6.0, s, 1).unwrap();
    let sums = score(&team);
    let still = diffippo_gpu::trajectory::TrajectorySet::new(
        starts
            .iter()
            .enumerate()
            .map(|(i, p)| diffippo_gpu::trajectory::Trajectory { id: i as u32, poses: vec![*p] })
            .collect(),
    );
    assert!(
        sums.objective() > 2.0 * score(&still).objective() + 0.05,
        "TIGRIS J {} vs staying put {}",
        sums.objective(),
        score(&still).objective()
    );
    // the second agent planned on what the first left: the team sees more than two agents
    // that each planned alone on the original belief
    let alone: Vec<_> = starts
        .iter()
        .map(|st| plan_team(&tig, &belief, std::slice::from_ref(st), 300.0, 6.0, s, 1).unwrap().trajectories.remove(0))
        .collect();
    let independent = score(&diffippo_gpu::trajectory::TrajectorySet::new(alone));
    assert!(sums.union_bv > independent.union_bv, "team {} vs independent {}", sums.union_bv, independent.union_bv);
}

#[test]
fn tigris_switches_change_the_search() {
    let (belief, _) = generate(Kind::Mixed, 96, 8);
    let start = [Pose::new(5.0, 5.0, 0.3)];
    let base = TigrisParams { iterations: 400, replans: 1, ..TigrisParams::default() };
    let run =
        |p: TigrisParams| plan_team(&Tigris { params: p }, &belief, &start, 250.0, 6.0, Sensor::default(), 2).unwrap();
    let all = run(base);
    for (name, v) in [
        ("near", TigrisParams { near: false, ..base }),
        ("prune", TigrisParams { prune: false, ..base }),
        ("closed", TigrisParams { closed: false, ..base }),
        ("smooth", TigrisParams { smooth: false, ..base }),
        ("detection reward", TigrisParams { reward: tigris::TigrisReward::Detection, ..base }),
        ("prior scale 0.5", TigrisParams { prior_scale: 0.5, ..base }),
    ] {
        assert_ne!(run(v), all, "switching off {name} must change the result");
    }
}

#[test]
fn bayes_update_matches_the_formula() {
    // one negative observation of p = 0.3 with TPR = 0.9, TNR = 0.8:
    // p' = (1 - 0.9) 0.3 / ((1 - 0.9) 0.3 + 0.8 0.7) = 0.03 / 0.59
    let p = tigris::negative_posterior(0.3, 1, 0.9, 0.8);
    assert!((p - 0.03 / 0.59).abs() < 1e-12, "{p}");
    // k observations compose: two single updates equal one double update
    let once = tigris::negative_posterior(0.3, 1, 0.9, 0.8);
    assert!(
        (tigris::negative_posterior(once, 1, 0.9, 0.8) - tigris::negative_posterior(0.3, 2, 0.9, 0.8)).abs() < 1e-12
    );
    assert_eq!(tigris::negative_posterior(0.0, 3, 0.9, 0.9), 0.0);
    // optimistic reward: the larger of the two entropy reductions, never negative
    let h = |q: f64| -(q * q.ln() + (1.0 - q) * (1.0 - q).ln());
    let (tpr, tnr, q) = (0.9, 0.9, 0.2);
    let pos = tpr * q + (1.0 - tnr) * (1.0 - q);
    let want = (h(q) - h(tpr * q / pos)).max(h(q) - h((1.0 - tpr) * q / (1.0 - pos))).max(0.0);
    assert!((tigris::optimistic_reward(q, tpr, tnr) - want).abs() < 1e-12);
    assert_eq!(tigris::optimistic_reward(0.0, tpr, tnr), 0.0);
    // detection reward: the gains of n looks add up to the mass detected, p (1 - (1 - TPR)^n)
    let (p, tpr, n) = (0.6, 0.7, 5);
    let total: f64 = (0..n).map(|k| tigris::detection_gain(p, k, tpr)).sum();
    assert!((total - p * (1.0 - 0.3f64.powi(n as i32))).abs() < 1e-12);
    assert!((tigris::undetected(p, n, tpr) - (p - total)).abs() < 1e-12);
}

#[test]
fn resampling_and_smoothing() {
    let line: Vec<Pose> = (0..11).map(|i| Pose::new(i as f64 * 3.0, 5.0, 0.0)).collect();
    let r = resample_count(&line, 4);
    assert_eq!(r.len(), 4);
    assert!((r[1].x - 10.0).abs() < 1e-9 && (r[3].x - 30.0).abs() < 1e-9);
    // Savitzky-Golay keeps straight lines and the ends, and does not lengthen a zigzag
    let s = savitzky_golay(&line);
    for (a, b) in s.iter().zip(&line) {
        assert!((a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9);
    }
    let zig: Vec<Pose> = (0..20).map(|i| Pose::new(i as f64 * 2.0, if i % 2 == 0 { 0.0 } else { 1.0 }, 0.0)).collect();
    let sz = savitzky_golay(&zig);
    assert!(path_length(&sz) < path_length(&zig));
    assert_eq!((sz[0].x, sz[0].y), (zig[0].x, zig[0].y));
    assert_eq!((sz[19].x, sz[19].y), (zig[19].x, zig[19].y));
}

#[test]
fn benchmark_report_on_a_tiny_dataset_has_every_column() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let out = dir.path().join("report");
    let bin = env!("CARGO_BIN_EXE_diffippo-gpu");
    for (kind, seed) in [("blobs", "1"), ("gaussians", "2")] {
        let o = std::process::Command::new(bin)
            .args([
                "dataset", "--kind", kind, "--count", "2", "--size", "64", "--seed", seed, "--shard", "0/1", "--out",
            ])
            .arg(&data)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // a second kind in the same folder keeps the first's manifest
        assert!(data.join(format!("manifest-{kind}-0-of-1.jsonl")).is_file());
    }
    assert!(data.join("manifest-blobs-0-of-1.jsonl").is_file());
    let o = std::process::Command::new(bin)
        .args([
            "benchmark",
            "--cpu",
            "--k",
            "1,2",
            "--iterations",
            "40",
            "--replans",
            "1",
            "--budget",
            "120",
            "--dataset",
        ])
        .arg(&data)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for col in [
        "Norm. Det.",
        "Path Len.",
        "Norm. Cov.",
        "Expl. Eff. x 1e4",
        "Planning time",
        "Avg. Norm. Det.",
        "Avg. Path Len.",
        "Redundancy",
    ] {
        assert!(md.contains(col), "report lacks {col}:\n{md}");
    }
    for row in ["| blobs | tigris", "| gaussians | greedy", "| all | lawnmower", "| K = 2 | tigris"] {
        assert!(md.contains(row), "report lacks {row}:\n{md}");
    }
    let csv = std::fs::read_to_string(out.join("per_map.csv")).unwrap();
    // 4 maps x 3 planners x 2 team sizes, plus the header
    assert_eq!(csv.lines().count(), 1 + 4 * 3 * 2, "{csv}");
    for f in ["detection_vs_length.png", "detection_vs_k.png", "redundancy_vs_k.png"] {
        assert!(image::open(out.join(f)).is_ok(), "{f}");
    }
}

#[test]
fn plan_command_reports_lengths_and_refuses_bad_starts() {
    let dir = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_diffippo-gpu");
    let (b, _) = generate(Kind::Gaussians, 64, 4);
    let bp = dir.path().join("b.npy");
    b.save(&bp).unwrap();
    let out = dir.path().join("t.csv");
    let run = |extra: &[&str]| {
        std::process::Command::new(bin)
            .args(["plan", "--belief", bp.to_str().unwrap(), "--out", out.to_str().unwrap(), "--seed", "3"])
            .args(extra)
            .output()
            .unwrap()
    };
    let o = run(&["--planner", "greedy", "--k", "2", "--budget", "100", "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let lengths: Vec<f64> = j["lengths"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(lengths.len(), 2);
    assert!((j["total_length"].as_f64().unwrap() - lengths.iter().sum::<f64>()).abs() < 1e-9);
    let t = diffippo_gpu::trajectory::TrajectorySet::read_csv(&out).unwrap();
    assert_eq!(t.len(), 2);
    std::fs::remove_file(&out).unwrap();
    for (args, want) in [
        (vec!["--planner", "tigris", "--start", "100,5,0"], "outside"),
        (vec!["--planner", "lawnmower", "--k", "3", "--start", "5,5,0", "--start", "6,6,0"], "--start"),
        (vec!["--planner", "greedy", "--budget=-4"], "--budget"),
        (vec!["--planner", "tigris", "--reward-fraction", "0"], "--reward-fraction"),
        (vec!["--planner", "tigris", "--total-budget=-5"], "--total-budget"),
        (vec!["--planner", "greedy", "--refine", "3", "--refine-step", "0"], "--refine-step"),
    ] {
        let o = run(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert!(String::from_utf8_lossy(&o.stderr).contains(want), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
        assert!(!out.exists(), "{args:?} left output behind");
    }
}

#[test]
fn a_lawnmower_team_from_one_home_splits_the_map_into_strips() {
    let (belief, _) = generate(Kind::Blobs, 96, 5);
    let s = Sensor { r_max: 8.0, ..Sensor::default() };
    let home = [Pose::new(2.0, 2.0, 0.0); 3];
    let lm = Lawnmower { bbox: false, spacing: 4.0 };
    let team = plan_team(&lm, &belief, &home, 2000.0, 4.0, s, 1).unwrap();
    let poses: Vec<Vec<Pose>> = team.trajectories.iter().map(|t| t.poses.clone()).collect();
    for (n, p) in poses.iter().enumerate() {
        // past the transit from home, agent n stays in strip n (32 px wide)
        let sweep = &p[p.len() / 4..];
        let inside =
            sweep.iter().filter(|q| q.x >= n as f64 * 32.0 - 1.0 && q.x <= (n + 1) as f64 * 32.0 + 1.0).count();
        assert!(inside as f64 > 0.95 * sweep.len() as f64, "agent {n}: {inside} of {} poses in its strip", sweep.len());
    }
    let sums = twin::forward(&belief, &poses, &s).sums;
    let v_total: f64 = sums.per_traj.iter().map(|p| p.1).sum();
    let redundancy = (v_total - sums.union_v).max(0.0) / v_total;
    assert!(redundancy < 0.2, "redundancy {redundancy} (the same lanes thrice give about 0.64)");
}

#[test]
fn plan_gives_every_drone_of_the_team_the_one_start() {
    let dir = tempfile::tempdir().unwrap();
    let (b, _) = generate(Kind::Gaussians, 64, 4);
    let bp = dir.path().join("b.npy");
    b.save(&bp).unwrap();
    let out = dir.path().join("t.csv");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_diffippo-gpu"))
        .args(["plan", "--belief", bp.to_str().unwrap(), "--out", out.to_str().unwrap(), "--planner", "lawnmower"])
        .args(["--k", "3", "--start", "5,6,0.5", "--budget", "300"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t = diffippo_gpu::trajectory::TrajectorySet::read_csv(&out).unwrap();
    assert_eq!(t.len(), 3);
    for tr in &t.trajectories {
        assert_eq!((tr.poses[0].x, tr.poses[0].y), (5.0, 6.0));
    }
    assert!(t.trajectories[0].poses != t.trajectories[1].poses, "the drones do not fly one path");
}

/// `benchmark --shard I/N` over two dataset folders, then `benchmark-merge`, gives the rows
/// of the unsharded run (same scores; timings aside) and its report with the paper's tables.
#[test]
fn sharded_benchmarks_merge_into_the_whole_run() {
    let dir = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_diffippo-gpu");
    let ok = |args: &[&str]| {
        let o = std::process::Command::new(bin).args(args).output().unwrap();
        assert!(o.status.success(), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
    };
    let p = |n: &str| dir.path().join(n).display().to_string();
    ok(&["dataset", "--kind", "blobs", "--count", "3", "--size", "48", "--seed", "4", "--out", &p("blobs")]);
    ok(&["dataset", "--kind", "mixed", "--count", "2", "--size", "48", "--seed", "5", "--out", &p("mixed")]);
    let bench = |out: &str, shard: Option<&str>| {
        let mut a = vec!["benchmark", "--cpu", "--planners", "greedy,lawnmower", "--k", "1,2", "--budget", "100"];
        let (pb, pm) = (p("blobs"), p("mixed"));
        a.extend(["--dataset", pb.as_str(), pm.as_str()]);
        let o = p(out);
        a.extend(["--out", o.as_str()]);
        if let Some(s) = shard {
            a.extend(["--shard", s]);
        }
        ok(&a);
    };
    bench("whole", None);
    bench("s0", Some("0/2"));
    bench("s1", Some("1/2"));
    assert!(dir.path().join("s1/per_map-1-of-2.csv").is_file());
    ok(&["benchmark-merge", "--from", &p("s0"), &p("s1"), "--out", &p("merged")]);
    let rows = |d: &str| -> Vec<String> {
        let text = std::fs::read_to_string(dir.path().join(d).join("per_map.csv")).unwrap();
        let mut v: Vec<String> = text.lines().skip(1).map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect(); // drop planning_s
        v.sort();
        v
    };
    let whole = rows("whole");
    assert_eq!(whole.len(), 5 * 2 * 2);
    assert_eq!(rows("merged"), whole);
    let md = std::fs::read_to_string(dir.path().join("merged/report.md")).unwrap();
    for want in [
        "| blobs | greedy",
        "| mixed | lawnmower",
        "| all | greedy",
        "| K = 2 | lawnmower",
        "The paper's Table I",
        "| All | Diff-IPPO | 0.8149",
    ] {
        assert!(md.contains(want), "merged report lacks {want}:\n{md}");
    }
    // a folder without benchmark output is refused by name
    let o = std::process::Command::new(bin)
        .args(["benchmark-merge", "--from", &p("blobs"), "--out", &p("m2")])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("per_map"), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn plan_on_a_one_row_map_draws_starts_inside_it() {
    let dir = tempfile::tempdir().unwrap();
    let data: Vec<f32> = (0..64).map(|i| (i as f32 / 63.0).sin().abs()).collect();
    let b = diffippo_gpu::map::BeliefMap::new(1, 64, data, std::path::Path::new("thin")).unwrap();
    let bp = dir.path().join("thin.npy");
    b.save(&bp).unwrap();
    let out = dir.path().join("t.csv");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_diffippo-gpu"))
        .args(["plan", "--planner", "greedy", "--belief", bp.to_str().unwrap(), "--budget", "30", "--drones", "2"])
        .args(["--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t = diffippo_gpu::trajectory::TrajectorySet::read_csv(&out).unwrap();
    assert!(t.trajectories.iter().all(|tr| tr.poses[0].y == 0.0 && tr.poses[0].x <= 63.0));
}
