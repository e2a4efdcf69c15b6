//! Synthetic belief datasets: values in [0, 1], same seed -> same bytes, shards merge.

use std::collections::BTreeSet;
use std::path::Path;

use diffippo_gpu::dataset::{generate, write, DatasetSpec, Kind, Shard};
use diffippo_gpu::map::BeliefMap;

fn spec(kind: Kind, count: usize, out: &Path, shard: Option<Shard>) -> DatasetSpec {
    DatasetSpec { kind, count, size: 64, seed: 42, out: out.to_path_buf(), shard }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v = Vec::new();
    for sub in ["maps", "previews"] {
        let mut names: Vec<_> = std::fs::read_dir(dir.join(sub)).unwrap().flatten().map(|e| e.path()).collect();
        names.sort();
        for p in names {
            v.push((format!("{sub}/{}", p.file_name().unwrap().to_string_lossy()), std::fs::read(&p).unwrap()));
        }
    }
    v
}

#[test]
fn maps_are_in_unit_range_and_kinds_differ() {
    for kind in [Kind::Blobs, Kind::Gaussians, Kind::Mixed] {
        for seed in 0..6 {
            let (b, _) = generate(kind, 96, seed);
            assert!(b.data.iter().all(|v| (0.0..=1.0).contains(v)), "{kind:?} {seed}");
            let max = b.data.iter().copied().fold(0.0f32, f32::max);
            assert!(max > 0.2, "{kind:?} seed {seed}: nearly empty map (max {max})");
        }
    }
    // blobs are plateaus (many cells near their intensity), scattered Gaussians are sparse peaks
    let frac_above = |k: Kind| -> f64 {
        (0..8)
            .map(|s| {
                let (b, _) = generate(k, 96, s);
                b.data.iter().filter(|&&v| v > 0.2).count() as f64 / b.data.len() as f64
            })
            .sum::<f64>()
            / 8.0
    };
    let (fb, fg) = (frac_above(Kind::Blobs), frac_above(Kind::Gaussians));
    assert!(fb > 2.0 * fg, "blobs cover {fb}, gaussians {fg}");
}

#[test]
fn same_seed_same_bytes_and_shards_merge() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let entries = write(&spec(Kind::Mixed, 7, a.path(), None), &|| {}).unwrap();
    assert_eq!(entries.len(), 7);
    write(&spec(Kind::Mixed, 7, b.path(), None), &|| {}).unwrap();
    assert_eq!(files(a.path()), files(b.path()));
    assert_eq!(
        std::fs::read(a.path().join("manifest-mixed.jsonl")).unwrap(),
        std::fs::read(b.path().join("manifest-mixed.jsonl")).unwrap()
    );

    // three shards in one folder: the same maps, and manifests that concatenate to the whole
    let c = tempfile::tempdir().unwrap();
    let mut lines = BTreeSet::new();
    for i in 0..3 {
        let sp = spec(Kind::Mixed, 7, c.path(), Some(Shard { index: i, count: 3 }));
        write(&sp, &|| {}).unwrap();
        for l in std::fs::read_to_string(sp.manifest_path()).unwrap().lines() {
            lines.insert(l.to_string());
        }
    }
    let whole: BTreeSet<String> =
        std::fs::read_to_string(a.path().join("manifest-mixed.jsonl")).unwrap().lines().map(str::to_string).collect();
    assert_eq!(lines, whole);
    assert_eq!(files(a.path()), files(c.path()));
    // the manifest points at loadable maps
    let first: serde_json::Value = serde_json::from_str(whole.iter().next().unwrap()).unwrap();
    let m = BeliefMap::load(&a.path().join(first["file"].as_str().unwrap())).unwrap();
    assert_eq!((m.height, m.width), (64, 64));
    assert!(first["params"].is_object() && first["kind"] == "mixed");
}

#[test]
fn bad_dataset_flags_are_refused() {
    assert!("2/2".parse::<Shard>().is_err());
    assert!("1/0".parse::<Shard>().is_err());
    assert!("x/3".parse::<Shard>().is_err());
    assert_eq!("1/3".parse::<Shard>().unwrap(), Shard { index: 1, count: 3 });
    let d = tempfile::tempdir().unwrap();
    assert!(write(&spec(Kind::Blobs, 0, d.path(), None), &|| {}).is_err());
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_diffippo-gpu"))
        .args(["dataset", "--kind", "blobs", "--count", "3", "--seed", "1", "--shard", "3/3", "--out"])
        .arg(d.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--shard"), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn expert_data_is_resampled_and_resumable() {
    use diffippo_gpu::dataset::{write_with, Expert};
    use diffippo_gpu::planner::{Tigris, TigrisParams};
    let d = tempfile::tempdir().unwrap();
    let sp = spec(Kind::Blobs, 4, d.path(), None);
    let expert = Expert {
        planner: Box::new(Tigris { params: TigrisParams { iterations: 60, replans: 2, ..TigrisParams::default() } }),
        poses: 32,
        budget: 150.0,
        sensor: diffippo_gpu::sensor::Sensor::default(),
        team: diffippo_gpu::planner::TeamOpts { total_budget: 120.0, ..Default::default() },
        settings: "iterations 60, replans 2".into(),
    };
    let entries = write_with(&sp, Some(&expert), &|| {}).unwrap();
    assert_eq!(sp.pending(true), 0);
    let first = d.path().join(entries[1].expert.as_ref().unwrap());
    let t = diffippo_gpu::trajectory::TrajectorySet::read_csv(&first).unwrap();
    assert_eq!(t.trajectories[0].poses.len(), 32);
    assert!(t.trajectories[0].path_length() <= 120.0 + 1e-6, "the total budget caps the expert");
    assert!(t.trajectories[0].path_length() > 100.0, "{}", t.trajectories[0].path_length());
    assert!((t.trajectories[0].path_length() - entries[1].expert_length.unwrap()).abs() < 1e-9);
    let steps: Vec<f64> =
        t.trajectories[0].poses.windows(2).map(|w| (w[1].x - w[0].x).hypot(w[1].y - w[0].y)).collect();
    // equal arc length between poses: chords equal it on straight stretches and are shorter
    // only across corners
    let longest = steps.iter().copied().fold(0.0f64, f64::max);
    let even = steps.iter().filter(|&&s| s > 0.9 * longest).count();
    assert!(even * 10 >= steps.len() * 8, "arc-length resampling: {steps:?}");
    // a killed run: one expert and one map missing; the rerun makes exactly those again
    let before = std::fs::read(&first).unwrap();
    let untouched = d.path().join(entries[2].expert.as_ref().unwrap());
    let mtime = std::fs::metadata(&untouched).unwrap().modified().unwrap();
    std::fs::remove_file(&first).unwrap();
    std::fs::remove_file(d.path().join(&entries[3].file)).unwrap();
    assert_eq!(sp.pending(true), 2);
    std::thread::sleep(std::time::Duration::from_millis(20));
    write_with(&sp, Some(&expert), &|| {}).unwrap();
    assert_eq!(std::fs::read(&first).unwrap(), before, "the same seed must give the same expert");
    assert_eq!(std::fs::metadata(&untouched).unwrap().modified().unwrap(), mtime, "finished maps are skipped");
    assert_eq!(sp.pending(true), 0);
}

/// Issue 28 point 3: a resume with other parameters is refused naming the flag (the
/// directory untouched), a truncated or foreign map is made again, and a directory with maps
/// but no record is not adopted.
#[test]
fn resume_checks_parameters_and_every_file() {
    use diffippo_gpu::dataset::{record_name, write_with, Expert};
    use diffippo_gpu::planner::{Greedy, Planner};
    let d = tempfile::tempdir().unwrap();
    let sp = spec(Kind::Blobs, 3, d.path(), None);
    write(&sp, &|| {}).unwrap();
    let record = std::fs::read_to_string(d.path().join(record_name(Kind::Blobs))).unwrap();
    assert!(record.contains("\"size\": 64") && record.contains("\"seed\": 42"), "{record}");
    let snapshot = files(d.path());
    let other = |f: &dyn Fn(&mut DatasetSpec)| {
        let mut s = sp.clone();
        f(&mut s);
        write(&s, &|| {}).unwrap_err().to_string()
    };
    for (e, flag) in [
        (other(&|s| s.size = 32), "--size = 64, not 32"),
        (other(&|s| s.seed = 7), "--seed = 42, not 7"),
        (other(&|s| s.count = 5), "--count = 3, not 5"),
    ] {
        assert!(e.contains(flag), "{e}");
    }
    let greedy = |poses: usize, settings: &str| Expert {
        planner: Box::new(Greedy::default()) as Box<dyn Planner>,
        poses,
        budget: 100.0,
        sensor: diffippo_gpu::sensor::Sensor::default(),
        team: Default::default(),
        settings: settings.into(),
    };
    let e = write_with(&sp, Some(&greedy(16, "a")), &|| {}).unwrap_err().to_string();
    assert!(e.contains("--expert = none"), "{e}");
    assert_eq!(files(d.path()), snapshot, "a refused resume changes nothing");
    // a truncated map and a foreign (valid but different) one are made again
    let m1 = d.path().join("maps/blobs_000001.npy");
    let bytes = std::fs::read(&m1).unwrap();
    std::fs::write(&m1, &bytes[..bytes.len() / 2]).unwrap();
    generate(Kind::Blobs, 64, 999).0.save_npy(&d.path().join("maps/blobs_000002.npy")).unwrap();
    assert_eq!(sp.pending(false), 0, "the files exist");
    write(&sp, &|| {}).unwrap();
    assert_eq!(files(d.path()), snapshot, "damaged maps are made again, byte for byte");
    // the expert's own parameters are recorded too
    let e2 = tempfile::tempdir().unwrap();
    let se = spec(Kind::Blobs, 2, e2.path(), None);
    write_with(&se, Some(&greedy(16, "a")), &|| {}).unwrap();
    let e = write_with(&se, Some(&greedy(24, "a")), &|| {}).unwrap_err().to_string();
    assert!(e.contains("--expert-poses = 16, not 24"), "{e}");
    let e = write_with(&se, Some(&greedy(16, "b")), &|| {}).unwrap_err().to_string();
    assert!(e.contains("planner's flags"), "{e}");
    // a short expert file is made again
    let x = e2.path().join("experts/blobs_000000.csv");
    let good = std::fs::read(&x).unwrap();
    let text = String::from_utf8(good.clone()).unwrap();
    std::fs::write(&x, text.lines().take(5).collect::<Vec<_>>().join("\n")).unwrap();
    write_with(&se, Some(&greedy(16, "a")), &|| {}).unwrap();
    assert_eq!(std::fs::read(&x).unwrap(), good);
    // maps without a record are not adopted
    std::fs::remove_file(d.path().join(record_name(Kind::Blobs))).unwrap();
    let e = write(&sp, &|| {}).unwrap_err().to_string();
    assert!(e.contains("holds blobs maps but no dataset-blobs.json"), "{e}");
    // another kind beside them has its own record
    write(&spec(Kind::Gaussians, 2, d.path(), None), &|| {}).unwrap();
}
