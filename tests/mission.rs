//! `run`, the mission end to end, through the binary: every output file's schema, a
//! detection with a known answer, bad inputs, and an interrupted run that leaves nothing.

mod common;

use std::path::{Path, PathBuf};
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

/// A small town (300 m at 1 m/px) with `fires` burning buildings, written into `dir`.
fn town(dir: &Path, fires: usize) -> PathBuf {
    let w = dir.join(format!("town{fires}"));
    let o = run(&[
        "world",
        "--seed",
        "900001",
        "--size-m",
        "300",
        "--fires",
        &fires.to_string(),
        "--belief-size",
        "0",
        "--out",
        w.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    w
}

/// The flags of a quick mission on the small town: a 64-cell belief, short rounds.
fn quick<'a>(world: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "run",
        "--world",
        world,
        "--belief-size",
        "64",
        "--drones",
        "1,2",
        "--runs",
        "2",
        "--round-m",
        "600",
        "--max-rounds",
        "3",
        "--out",
        out,
        "--json",
    ]
}

#[test]
fn a_mission_writes_every_file_with_its_schema() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let w = town(dir.path(), 1);
    let out = dir.path().join("mission");
    let args = quick(w.to_str().unwrap(), out.to_str().unwrap());
    let o = run(&[&args[..], &["--origin-latlon", "47.0,8.0", "--svg"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(j["teams"], on_disk["teams"], "stdout and summary.json agree");
    assert_eq!(j["query"], "burning building");
    assert_eq!(j["planner"], "greedy");
    let teams = j["teams"].as_array().unwrap();
    assert_eq!(teams.iter().map(|t| t["drones"].as_u64().unwrap()).collect::<Vec<_>>(), [1, 2]);
    for t in teams {
        assert_eq!(t["runs"], 2);
        let per = t["first_detection_s"]["per_run"].as_array().unwrap();
        assert_eq!(per.len(), 2);
        let found = per.iter().filter(|v| v.is_number()).count();
        assert_eq!(t["found"].as_u64().unwrap() as usize, found);
        if found > 0 {
            let mean = t["first_detection_s"]["mean"].as_f64().unwrap();
            assert!(mean > 0.0 && mean <= t["flight_time_s"]["max"].as_f64().unwrap() + 1e-9);
        }
        for r in t["per_run"].as_array().unwrap() {
            let pd = r["p_det"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&pd), "{r}");
            assert_eq!(r["path_length_m"].as_array().unwrap().len() as u64, t["drones"].as_u64().unwrap());
        }
    }
    // the image's extent in latitude/longitude: every GeoJSON position lies inside it
    let frame = diffippo_gpu::geo::Frame::at(47.0, 8.0).unwrap();
    let corners: Vec<[f64; 2]> = [[0.0, 0.0], [300.0, 0.0], [0.0, 300.0], [300.0, 300.0]]
        .iter()
        .map(|c| frame.to_latlon(c[0], c[1]).unwrap())
        .collect();
    let (lat0, lat1) =
        (corners.iter().map(|c| c[0]).fold(90.0, f64::min), corners.iter().map(|c| c[0]).fold(-90.0, f64::max));
    let (lon0, lon1) =
        (corners.iter().map(|c| c[1]).fold(180.0, f64::min), corners.iter().map(|c| c[1]).fold(-180.0, f64::max));
    for k in [1, 2] {
        let d = out.join(format!("k{k}"));
        for f in [
            "planned.csv",
            "flown.csv",
            "mission.geojson",
            "render.png",
            "render.svg",
            "belief_left.npy",
            "belief_left.png",
        ] {
            assert!(d.join(f).is_file(), "k{k}/{f}");
        }
        let svg = std::fs::read_to_string(d.join("render.svg")).unwrap();
        assert!(
            svg.contains("<svg") && svg.contains("data:image/png;base64,") && svg.matches("<polyline").count() >= k,
            "k{k}/render.svg"
        );
        let left = diffippo_gpu::map::BeliefMap::load(&d.join("belief_left.npy")).unwrap();
        assert_eq!((left.height, left.width), (64, 64), "the belief left is on the mission's grid");
        // the planned paths read back as trajectories, the flown states as a flight log
        let planned = diffippo_gpu::trajectory::TrajectorySet::read_csv(&d.join("planned.csv")).unwrap();
        assert_eq!(planned.len(), k);
        let fc = diffippo_gpu::export::geojson::read(&d.join("mission.geojson")).unwrap();
        let kinds: Vec<String> =
            fc.features.iter().map(|f| f.properties.as_ref().unwrap()["kind"].as_str().unwrap().to_string()).collect();
        assert!(kinds.contains(&"home".into()) && kinds.contains(&"target".into()), "{kinds:?}");
        assert_eq!(kinds.iter().filter(|k| *k == "planned").count(), k);
        let mut positions = Vec::new();
        for f in &fc.features {
            match &f.geometry.as_ref().unwrap().value {
                geojson::GeometryValue::Point { coordinates } => positions.push(coordinates.clone()),
                geojson::GeometryValue::LineString { coordinates } => positions.extend(coordinates.iter().cloned()),
                g => panic!("unexpected geometry {g:?}"),
            }
        }
        for p in &positions {
            let (lon, lat) = (p[0], p[1]);
            assert!(
                lon >= lon0 - 1e-9 && lon <= lon1 + 1e-9 && lat >= lat0 - 1e-9 && lat <= lat1 + 1e-9,
                "[{lon}, {lat}] outside the town"
            );
            assert_eq!(p.len(), 3, "[lon, lat, alt]");
        }
        // one QGroundControl plan per drone, field by field
        for n in 1..=k {
            let path = d.join(format!("drone-{n}.plan"));
            let raw: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
            assert_eq!(raw["fileType"], "Plan");
            assert_eq!(raw["version"], 1);
            assert!(raw["groundStation"].as_str().unwrap().starts_with("diffippo-gpu"));
            assert_eq!(raw["geoFence"]["version"], 2);
            assert_eq!(raw["rallyPoints"]["version"], 2);
            let m = &raw["mission"];
            assert_eq!(m["version"], 2);
            assert_eq!(m["firmwareType"], 12);
            assert_eq!(m["vehicleType"], 2);
            assert_eq!(m["cruiseSpeed"], 5.0);
            let home = m["plannedHomePosition"].as_array().unwrap();
            assert_eq!(home.len(), 3);
            let items = m["items"].as_array().unwrap();
            assert!(items.len() >= 3);
            assert_eq!(items[0]["command"], 22, "take-off first");
            assert_eq!(items[items.len() - 1]["command"], 20, "return to launch last");
            for (i, it) in items.iter().enumerate() {
                assert_eq!(it["type"], "SimpleItem");
                assert_eq!(it["doJumpId"], i + 1);
                assert_eq!(it["params"].as_array().unwrap().len(), 7);
            }
            for it in &items[1..items.len() - 1] {
                assert_eq!(it["command"], 16);
                assert_eq!(it["frame"], 3);
                let p = it["params"].as_array().unwrap();
                let (lat, lon, alt) = (p[4].as_f64().unwrap(), p[5].as_f64().unwrap(), p[6].as_f64().unwrap());
                assert!(lat >= lat0 && lat <= lat1 && lon >= lon0 && lon <= lon1);
                assert_eq!(alt, 40.0);
                let yaw = p[3].as_f64().unwrap();
                assert!((0.0..360.0).contains(&yaw));
            }
            // the take-off is at home
            let p0 = items[0]["params"].as_array().unwrap();
            assert_eq!((p0[4].as_f64(), p0[5].as_f64()), (home[0].as_f64(), home[1].as_f64()));
            let parsed = diffippo_gpu::export::qgc::PlanFile::read(&path).unwrap();
            assert_eq!(parsed.mission.items.len(), items.len());
        }
    }
    let runs = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    assert_eq!(runs.lines().count(), 1 + 4, "{runs}");
    // the same seed gives the same mission
    let out2 = dir.path().join("again");
    let args = quick(w.to_str().unwrap(), out2.to_str().unwrap());
    let o2 = run(&[&args[..], &["--origin-latlon", "47.0,8.0", "--svg"]].concat());
    assert!(o2.status.success(), "{}", stderr(&o2));
    let j2: serde_json::Value = serde_json::from_slice(&o2.stdout).unwrap();
    assert_eq!(j["teams"], j2["teams"]);
}

#[test]
fn a_target_under_the_home_is_found_as_the_drone_climbs_through_half_its_altitude() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let w = town(dir.path(), 1);
    let out = dir.path().join("m");
    // a 360 degree camera and the target at the home: in view from the moment the drone is
    // 20 m up (half the 40 m altitude), found 1 s later. The reference climbs at 2 m/s^2 to
    // 5 m/s: 20 m after 2.5 + (20 - 6.25) / 5 = 5.25 s, plus the controller's lag.
    let o = run(&[
        "run",
        "--world",
        w.to_str().unwrap(),
        "--belief-size",
        "64",
        "--drones",
        "1",
        "--runs",
        "1",
        "--home",
        "150,150",
        "--target",
        "150,150",
        "--camera-fov",
        "360",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let t = j["teams"][0]["first_detection_s"]["per_run"][0].as_f64().unwrap();
    assert!((6.25..8.5).contains(&t), "found at {t} s");
    assert_eq!(j["teams"][0]["per_run"][0]["found_by"], 1);
    // a target the camera never gets near within one short round is not found
    let out = dir.path().join("m2");
    let o = run(&[
        "run",
        "--world",
        w.to_str().unwrap(),
        "--belief-size",
        "64",
        "--drones",
        "1",
        "--runs",
        "1",
        "--home",
        "20,20",
        "--target",
        "290,290",
        "--round-m",
        "60",
        "--max-rounds",
        "1",
        "--planner",
        "lawnmower",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["teams"][0]["found"], 0);
    assert_eq!(j["teams"][0]["first_detection_s"]["per_run"][0], serde_json::Value::Null);
}

#[test]
fn shards_of_a_monte_carlo_concatenate_into_the_whole() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let w = town(dir.path(), 1);
    let rows = |extra: &[&str], name: &str, csv: &str| -> Vec<String> {
        let out = dir.path().join(name);
        let base = ["run", "--world", w.to_str().unwrap(), "--belief-size", "64", "--drones", "1", "--runs", "3"];
        let o =
            run(&[&base[..], extra, &["--round-m", "400", "--max-rounds", "2", "--out", out.to_str().unwrap()]]
                .concat());
        assert!(o.status.success(), "{}", stderr(&o));
        std::fs::read_to_string(out.join(csv)).unwrap().lines().skip(1).map(String::from).collect()
    };
    let whole = rows(&[], "whole", "runs.csv");
    let mut parts = rows(&["--shard", "0/2"], "s0", "runs-0-of-2.csv");
    parts.extend(rows(&["--shard", "1/2"], "s1", "runs-1-of-2.csv"));
    assert_eq!(parts.len(), 3);
    parts.sort_by_key(|r| r.split(',').nth(1).unwrap().parse::<usize>().unwrap());
    assert_eq!(parts, whole);
}

#[test]
fn bad_inputs_get_clear_errors_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let no_fire = town(dir.path(), 0);
    let out = dir.path().join("out");
    let o = run(&["run", "--world", no_fire.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no burning building"), "{}", stderr(&o));
    // an image without georeference or --origin-latlon
    let img = dir.path().join("photo.png");
    image::RgbImage::from_pixel(64, 64, image::Rgb([90, 120, 90])).save(&img).unwrap();
    let o = run(&["run", "--image", img.to_str().unwrap(), "--target", "10,10", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--origin-latlon") && stderr(&o).contains("no georeference"), "{}", stderr(&o));
    // ... and one placed but without a target to find
    let o = run(&[
        "run",
        "--image",
        img.to_str().unwrap(),
        "--origin-latlon",
        "47,8",
        "--metres-per-px",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--target"), "{}", stderr(&o));
    // a home outside the map
    let fire = town(dir.path(), 1);
    if common::gpu().is_some() {
        let o = run(&[
            "run",
            "--world",
            fire.to_str().unwrap(),
            "--belief-size",
            "64",
            "--home",
            "5000,10",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2));
        assert!(stderr(&o).contains("--home") && stderr(&o).contains("outside the map"), "{}", stderr(&o));
    }
    // a target outside the image, bad numbers
    for (flag, val, says) in [
        ("--target", "-5,10", "outside the image"),
        ("--speed", "0", "--speed"),
        ("--drones", "0", "--drones"),
        ("--dt", "0.5", "--dt"),
        ("--origin-latlon", "95,8", "latitude"),
    ] {
        let o = run(&["run", "--world", fire.to_str().unwrap(), flag, val, "--out", out.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{flag} {val}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{flag} {val}: {}", stderr(&o));
    }
    assert!(!out.exists(), "no output after an error");
    let left: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn a_mission_killed_midway_leaves_no_partial_output() {
    if common::gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let w = town(dir.path(), 1);
    let out = dir.path().join("mission");
    let mut child = bin()
        .args(["run", "--world", w.to_str().unwrap(), "--runs", "200", "--planner", "tigris", "--out"])
        .arg(&out)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // wait until the mission's temporary directory holds the belief map, then interrupt
    let t0 = std::time::Instant::now();
    let started = || {
        std::fs::read_dir(dir.path())
            .unwrap()
            .flatten()
            .any(|e| e.file_name().to_string_lossy().starts_with(".tmp") && e.path().join("belief.npy").exists())
    };
    while t0.elapsed().as_secs() < 60 && !started() {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert!(started(), "the mission never started writing");
    let st = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(st.success());
    assert_eq!(child.wait().unwrap().code(), Some(130));
    assert!(!out.exists(), "a killed mission left {}", out.display());
    let left: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}
