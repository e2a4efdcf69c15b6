//! Fuzzing on the stable toolchain (issue 28 point 10): proptest throws random bytes and
//! mutations of valid files (flipped bytes, special tokens spliced in, truncations) at every
//! parser a user feeds: npy, PNG, trajectory CSV, flight log, safetensors (the planner's and
//! CLIP's, and training checkpoints' metadata), world.json and airframe TOML. Each must return
//! a value or an error, never panic; a value it returns must be self-consistent. Cases are
//! bounded (FUZZ_CASES, default 96 a parser) and inputs small, so this runs in CI in seconds;
//! every run draws fresh cases (proptest's seed is random), and a failure prints the input.

use std::path::{Path, PathBuf};

use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence};

use diffippo_gpu::map::BeliefMap;
use diffippo_gpu::trajectory::TrajectorySet;

fn config() -> Config {
    let cases = std::env::var("FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(96);
    Config { cases, failure_persistence: Some(Box::new(FileFailurePersistence::Off)), ..Config::default() }
}

/// Tokens that break parsers written for well-formed numbers and text.
const TOKENS: &[&str] = &[
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e308",
    "1e309",
    "-0",
    "",
    "1e-320",
    "99999999999999999999999",
    "0x10",
    "\u{0}",
    "\"",
    ",",
    "\n",
    "{",
    "}",
    "[",
    "]",
    "=",
    "-1",
    "4294967296",
    "18446744073709551616",
    "\u{feff}",
    "é",
];

/// One change to a file's bytes.
#[derive(Debug, Clone)]
enum Edit {
    Byte(usize, u8),
    Token(usize, usize),
    Cut(usize),
    Delete(usize, usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        4 => (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Byte(i, b)),
        3 => (any::<usize>(), 0..TOKENS.len()).prop_map(|(i, t)| Edit::Token(i, t)),
        1 => any::<usize>().prop_map(Edit::Cut),
        1 => (any::<usize>(), 1usize..64).prop_map(|(i, n)| Edit::Delete(i, n)),
    ]
}

/// `seed` with `edits` applied; positions are taken modulo `within` (the whole file when
/// None: a header's edits stay in the header).
fn mutate(seed: &[u8], edits: &[Edit], within: Option<usize>) -> Vec<u8> {
    let mut v = seed.to_vec();
    for e in edits {
        let span = within.unwrap_or(v.len()).min(v.len()).max(1);
        match *e {
            Edit::Byte(i, b) if !v.is_empty() => v[i % span] = b,
            Edit::Token(i, t) => {
                let at = (i % span).min(v.len());
                v.splice(at..at, TOKENS[t].bytes());
            }
            Edit::Cut(n) => v.truncate(n % (v.len() + 1)),
            Edit::Delete(i, n) if !v.is_empty() => {
                let at = i % span.min(v.len());
                let end = (at + n).min(v.len());
                v.drain(at..end);
            }
            _ => {}
        }
    }
    v
}

/// Random bytes, or a mutation of `seed`.
fn input(seed: Vec<u8>, within: Option<usize>) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        1 => proptest::collection::vec(any::<u8>(), 0..512),
        4 => proptest::collection::vec(edit(), 1..8).prop_map(move |e| mutate(&seed, &e, within)),
    ]
}

/// A file of `bytes` named `name` in a fresh directory (kept alive with it).
fn file(name: &str, bytes: &[u8]) -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join(name);
    std::fs::write(&p, bytes).unwrap();
    (d, p)
}

fn valid_npy() -> Vec<u8> {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("b.npy");
    diffippo_gpu::belief::synthetic::gaussians(6, 5, 2, 1).save(&p).unwrap();
    std::fs::read(p).unwrap()
}

fn valid_png() -> Vec<u8> {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("b.png");
    diffippo_gpu::belief::synthetic::gaussians(8, 8, 2, 1).save(&p).unwrap();
    std::fs::read(p).unwrap()
}

fn valid_flight_log() -> Vec<u8> {
    use diffippo_gpu::io::flight_log::{write, Row};
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("f.csv");
    let rows = (0..4).map(|i| Row {
        traj: (i % 2) as u32,
        time: 0.1 * (i / 2 + 1) as f64,
        p: [i as f64, 2.0, 30.0],
        v: [0.5, 0.0, 0.0],
        euler: [0.0, 0.01, 0.3],
        cmd: [3.7; 4],
    });
    write(&p, rows).unwrap();
    std::fs::read(p).unwrap()
}

fn header_len(st: &[u8]) -> usize {
    8 + u64::from_le_bytes(st[..8].try_into().unwrap()) as usize
}

fn world_files() -> &'static (Vec<u8>, Vec<u8>) {
    use diffippo_gpu::world::{generate, Style, WorldSpec};
    static FILES: std::sync::OnceLock<(Vec<u8>, Vec<u8>)> = std::sync::OnceLock::new();
    FILES.get_or_init(|| {
        let w = generate(&WorldSpec { seed: 3, size_m: 100.0, gsd: 2.0, style: Style::Suburb, fires: 1 }).unwrap();
        let files = w.encode().unwrap();
        let get = |n: &str| files.iter().find(|f| f.0 == n).unwrap().1.clone();
        (get("world.json"), get("rgb.png"))
    })
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn npy_maps(bytes in input(valid_npy(), None)) {
        let (_d, p) = file("b.npy", &bytes);
        if let Ok(b) = BeliefMap::load(&p) {
            prop_assert_eq!(b.data.len(), b.height * b.width);
        }
    }

    #[test]
    fn png_maps_and_images(bytes in input(valid_png(), None)) {
        let (_d, p) = file("b.png", &bytes);
        if let Ok(b) = BeliefMap::load(&p) {
            prop_assert_eq!(b.data.len(), b.height * b.width);
        }
        if let Ok(img) = diffippo_gpu::io::image::read_rgb(&p) {
            prop_assert_eq!(img.as_raw().len(), 3 * (img.width() * img.height()) as usize);
        }
    }

    #[test]
    fn trajectory_csv(bytes in input(b"traj,t,x,y,theta\n0,0,1,2,0.5\n0,1,3.5,4,0\n1,0,5,5,1\n1,1,6,7,-2\n".to_vec(), None)) {
        if let Ok(set) = TrajectorySet::parse_csv(&bytes[..], Path::new("fuzz.csv")) {
            for t in &set.trajectories {
                prop_assert!(!t.poses.is_empty());
                prop_assert!(t.poses.iter().all(|p| p.x.is_finite() && p.y.is_finite() && p.theta.is_finite()));
            }
        }
    }

    #[test]
    fn flight_logs(bytes in input(valid_flight_log(), None)) {
        let (_d, p) = file("f.csv", &bytes);
        if let Ok(paths) = diffippo_gpu::io::flight_log::read_flown(&p, 2.0, [0.0, 0.0]) {
            prop_assert!(paths.iter().flatten().all(|(x, y)| x.is_finite() && y.is_finite()));
        }
    }

    #[test]
    fn planner_safetensors(bytes in {
        let st = diffippo_gpu::model::unet::Weights::random(&diffippo_gpu::model::unet::UnetConfig::tiny(), 1)
            .unwrap()
            .to_bytes(true)
            .unwrap();
        let h = header_len(&st);
        input(st, Some(h))
    }) {
        let _ = diffippo_gpu::model::unet::Weights::from_bytes(&bytes, "fuzz.safetensors");
        let _ = diffippo_gpu::train::checkpoint::read_meta(&bytes, "fuzz.safetensors", "planner");
    }

    #[test]
    fn clip_safetensors_and_config(
        st in {
            let st = std::fs::read(root().join("weights/clip-aerial/model.safetensors")).unwrap();
            let h = header_len(&st);
            input(st, Some(h))
        },
        cfg in input(std::fs::read(root().join("weights/clip-aerial/config.json")).unwrap(), None),
        which in 0..3u8,
    ) {
        let good_cfg = std::fs::read(root().join("weights/clip-aerial/config.json")).unwrap();
        let good_st = std::fs::read(root().join("weights/clip-aerial/model.safetensors")).unwrap();
        let (c, s) = match which {
            0 => (&cfg, &good_st),
            1 => (&good_cfg, &st),
            _ => (&cfg, &st),
        };
        let _ = diffippo_gpu::model::clip::ClipWeights::from_bytes(c, s, Path::new("fuzz-clip"));
    }

    #[test]
    fn world_json(bytes in input(world_files().0.clone(), None)) {
        let rgb = &world_files().1;
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("world.json"), &bytes).unwrap();
        std::fs::write(d.path().join("rgb.png"), rgb).unwrap();
        if let Ok(g) = diffippo_gpu::units::GridScale::of_world(d.path(), 16, 16) {
            prop_assert!(g.metres_per_px.is_finite() && g.metres_per_px > 0.0);
        }
        let _ = diffippo_gpu::app::run::Scene::from_world(d.path(), None);
    }

    #[test]
    fn airframe_toml(bytes in input(std::fs::read(root().join("assets/airframe.toml")).unwrap(), None)) {
        let (_d, p) = file("a.toml", &bytes);
        if let Ok(a) = diffippo_gpu::sim::Airframe::load(&p) {
            prop_assert!(a.validate().is_ok());
            prop_assert!(a.max_stable_dt() >= 0.0);
        }
    }
}
