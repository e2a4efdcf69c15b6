//! The procedural world: reproducibility, ground truth consistent with the image, fires
//! inside their buildings, class proportions per style, class statistics, bad flags.
//!
//! `DIFFIPPO_UPDATE_GOLDEN=1 cargo test --release --test world` rewrites
//! tests/golden/world_hashes.json after a deliberate change to the generator.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;

use diffippo_gpu::world::{class, generate, Style, World, WorldSpec, CLASSES};

fn spec(seed: u64, style: Style, size_m: f64, gsd: f64, fires: usize) -> WorldSpec {
    WorldSpec { seed, size_m, gsd, style, fires }
}

const STYLES: [Style; 3] = [Style::Dense, Style::Suburb, Style::Industrial];

fn fnv64(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

#[test]
fn same_seed_same_bytes_for_any_thread_count() {
    let s = spec(11, Style::Dense, 400.0, 1.0, 2);
    let a = generate(&s).unwrap().encode().unwrap();
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let b = one.install(|| generate(&s).unwrap().encode().unwrap());
    let three = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
    let c = three.install(|| generate(&s).unwrap().encode().unwrap());
    for ((x, y), z) in a.iter().zip(&b).zip(&c) {
        assert_eq!(x.0, y.0);
        assert!(x.1 == y.1, "{}: differs between 1 thread and the default pool", x.0);
        assert!(x.1 == z.1, "{}: differs between 3 threads and the default pool", x.0);
    }
    let other = generate(&spec(12, Style::Dense, 400.0, 1.0, 2)).unwrap().encode().unwrap();
    assert!(a[0].1 != other[0].1, "another seed must give another image");
    let style2 = generate(&spec(11, Style::Suburb, 400.0, 1.0, 2)).unwrap().encode().unwrap();
    assert!(a[0].1 != style2[0].1, "another style must give another image");
}

/// The bytes of small worlds are pinned, so a change of platform, dependency or code that
/// alters the output is caught (the files written are deterministic encodings of these).
#[test]
fn output_bytes_match_the_golden_hashes() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden/world_hashes.json");
    let mut got = BTreeMap::new();
    for style in STYLES {
        let w = generate(&spec(5, style, 400.0, 1.0, 1)).unwrap();
        for (name, bytes) in w.encode().unwrap() {
            got.insert(format!("style{}/{name}", style.number()), fnv64(&bytes));
        }
    }
    if std::env::var("DIFFIPPO_UPDATE_GOLDEN").is_ok_and(|v| v == "1") {
        std::fs::write(&path, serde_json::to_string_pretty(&got).unwrap() + "\n").unwrap();
        eprintln!("rewrote {}", path.display());
        return;
    }
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (DIFFIPPO_UPDATE_GOLDEN=1 writes it)", path.display()));
    let want: BTreeMap<String, String> = serde_json::from_str(&text).unwrap();
    let bad: Vec<_> = want.iter().filter(|(k, v)| got.get(*k) != Some(v)).map(|(k, _)| k.clone()).collect();
    assert!(
        bad.is_empty(),
        "output bytes changed for {bad:?} (DIFFIPPO_UPDATE_GOLDEN=1 rewrites after a deliberate change)"
    );
}

fn pip(p: [f64; 2], poly: &[[f64; 2]]) -> bool {
    let mut inside = false;
    let mut j = poly.len() - 1;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[j]);
        if (a[1] > p[1]) != (b[1] > p[1]) && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0] {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// ENU metres of the centre of pixel (row, col), by world.json's mapping.
fn enu(w: &World, row: usize, col: usize) -> [f64; 2] {
    let m = &w.meta;
    [m.origin[0] + col as f64 * m.metres_per_px, m.origin[1] - row as f64 * m.metres_per_px]
}

#[test]
fn burning_buildings_are_inside_footprints_and_visible() {
    let extra = std::env::var("DIFFIPPO_TEST_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(2);
    for style in STYLES {
        for seed in [1u64, extra] {
            let w = generate(&spec(seed, style, 1000.0, 1.0, 3)).unwrap();
            let m = &w.meta;
            assert_eq!(m.burning.len(), 3, "{style:?} seed {seed}");
            assert_eq!(m.fires.len(), 3);
            let mut fire_px: BTreeMap<u32, usize> = BTreeMap::new();
            let mut smoke_on_roof: BTreeMap<u32, usize> = BTreeMap::new();
            for (k, &c) in w.classes.iter().enumerate() {
                let id = w.instances[k] as u32;
                if c == class::FIRE {
                    assert!(
                        m.burning.contains(&id),
                        "{style:?} seed {seed}: fire pixel {k} outside every burning building (instance {id})"
                    );
                    *fire_px.entry(id).or_default() += 1;
                }
                if c == class::SMOKE && m.burning.contains(&id) {
                    *smoke_on_roof.entry(id).or_default() += 1;
                }
            }
            for (f, &id) in m.fires.iter().zip(&m.burning) {
                let b = &m.buildings[id as usize - 1];
                assert_eq!(b.id, id);
                assert!(b.burning);
                assert!(pip(f.source, &b.footprint), "{style:?} seed {seed}: fire source outside building {id}");
                let roof = w.instances.iter().filter(|&&v| v as u32 == id).count();
                let n = fire_px.get(&id).copied().unwrap_or(0);
                assert!(
                    n >= 10 && n * 100 >= 3 * roof,
                    "{style:?} seed {seed}: building {id} shows only {n} fire pixels of {roof}"
                );
                let s = smoke_on_roof.get(&id).copied().unwrap_or(0);
                assert!(
                    s * 100 >= 3 * roof,
                    "{style:?} seed {seed}: smoke hides only {s} of {roof} roof pixels of building {id}"
                );
            }
            let burning_flags = m.buildings.iter().filter(|b| b.burning).count();
            assert_eq!(burning_flags, 3);
        }
    }
}

#[test]
fn footprints_in_world_json_match_the_instance_map() {
    for style in STYLES {
        for gsd in [1.0, 0.5] {
            let w = generate(&spec(3, style, 500.0, gsd, 1)).unwrap();
            let m = &w.meta;
            assert_eq!(m.width, (500.0 / gsd) as usize);
            let mut count = vec![0usize; m.buildings.len() + 1];
            let mut inside = vec![0usize; m.buildings.len() + 1];
            for row in 0..w.height {
                for col in 0..w.width {
                    let id = w.instances[row * w.width + col] as usize;
                    if id == 0 {
                        continue;
                    }
                    assert!(id <= m.buildings.len(), "instance {id} has no building in world.json");
                    count[id] += 1;
                    inside[id] += pip(enu(&w, row, col), &m.buildings[id - 1].footprint) as usize;
                }
            }
            let size = m.size_m;
            for b in &m.buildings {
                let id = b.id as usize;
                if b.footprint.iter().any(|p| p[0] < 0.0 || p[1] < 0.0 || p[0] > size || p[1] > size) {
                    continue; // cut by the image border
                }
                let px_area = b.area_m2 / (gsd * gsd);
                if px_area < 40.0 {
                    continue;
                }
                let n = count[id] as f64;
                assert!(
                    (n - px_area).abs() <= 0.25 * px_area,
                    "{style:?} gsd {gsd}: building {id} has {n} px, footprint {px_area:.0} px"
                );
                assert!(
                    inside[id] as f64 >= 0.97 * n,
                    "{style:?} gsd {gsd}: building {id}: {} of {n} px inside its footprint",
                    inside[id]
                );
            }
        }
    }
}

#[test]
fn the_layout_does_not_depend_on_the_pixel_size() {
    let a = generate(&spec(8, Style::Suburb, 600.0, 1.0, 1)).unwrap();
    let b = generate(&spec(8, Style::Suburb, 600.0, 2.0, 1)).unwrap();
    assert_eq!(b.width, 300);
    let fa = serde_json::to_value(&a.meta.buildings).unwrap();
    let fb = serde_json::to_value(&b.meta.buildings).unwrap();
    assert_eq!(fa, fb, "the same seed at another gsd must place the same buildings");
    assert_eq!(a.meta.burning, b.meta.burning);
}

/// The stated class proportions of each style (README "Procedural worlds"), over seeds.
#[test]
fn class_proportions_are_in_the_stated_ranges() {
    type Range = (&'static str, f64, f64);
    let ranges: [(Style, &[Range]); 3] = [
        (
            Style::Dense,
            &[
                ("building", 0.08, 0.20),
                ("road", 0.08, 0.17),
                ("pavement", 0.04, 0.12),
                ("vehicle", 0.01, 0.04),
                ("grass", 0.10, 0.40),
                ("field", 0.10, 0.40),
            ],
        ),
        (
            Style::Suburb,
            &[
                ("building", 0.03, 0.09),
                ("road", 0.07, 0.13),
                ("grass", 0.22, 0.52),
                ("tree", 0.07, 0.32),
                ("vehicle", 0.004, 0.02),
            ],
        ),
        (
            Style::Industrial,
            &[("building", 0.05, 0.22), ("pavement", 0.035, 0.14), ("bare_soil", 0.05, 0.24), ("road", 0.07, 0.14)],
        ),
    ];
    for (style, want) in ranges {
        for seed in 0..4u64 {
            let w = generate(&spec(seed, style, 1000.0, 1.0, 1)).unwrap();
            let f = &w.meta.class_fractions;
            let sum: f64 = f.values().sum();
            assert!((sum - 1.0).abs() < 1e-4, "fractions sum to {sum}");
            assert!(!w.classes.contains(&0), "every pixel has a class");
            for &(name, lo, hi) in want {
                let v = f[name];
                assert!((lo..=hi).contains(&v), "{style:?} seed {seed}: {name} = {v:.4}, stated range {lo}..{hi}");
            }
            assert!(f["fire"] > 0.0 && f["smoke"] > 0.0);
        }
    }
}

/// Mean and spread of colour per class: classes must look different from one another and
/// none may be a flat colour.
#[test]
fn image_statistics_differ_between_classes() {
    for style in STYLES {
        let seed = std::env::var("DIFFIPPO_TEST_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(4);
        let w = generate(&spec(seed, style, 1000.0, 1.0, 2)).unwrap();
        let n = CLASSES.len();
        let mut sum = vec![[0f64; 3]; n];
        let mut sq = vec![[0f64; 3]; n];
        let mut cnt = vec![0usize; n];
        for (k, &c) in w.classes.iter().enumerate() {
            let c = c as usize;
            cnt[c] += 1;
            for ch in 0..3 {
                let v = w.rgb[k * 3 + ch] as f64;
                sum[c][ch] += v;
                sq[c][ch] += v * v;
            }
        }
        let mean: Vec<[f64; 3]> = (0..n).map(|c| sum[c].map(|s| s / cnt[c].max(1) as f64)).collect();
        let sd: Vec<[f64; 3]> = (0..n)
            .map(|c| {
                let k = cnt[c].max(1) as f64;
                [0, 1, 2].map(|ch| (sq[c][ch] / k - mean[c][ch] * mean[c][ch]).max(0.0).sqrt())
            })
            .collect();
        let present: Vec<usize> = (1..n).filter(|&c| cnt[c] >= 40).collect();
        for &c in &present {
            let s = sd[c].iter().sum::<f64>() / 3.0;
            assert!(s > 4.0, "{style:?}: {} is nearly flat (sd {s:.1})", CLASSES[c].name);
        }
        // Feature: mean and spread of each channel. Vehicles of every colour average to
        // grey, but their spread sets them apart from asphalt.
        for (i, &a) in present.iter().enumerate() {
            for &b in &present[i + 1..] {
                let d = (0..3)
                    .map(|ch| (mean[a][ch] - mean[b][ch]).powi(2) + (sd[a][ch] - sd[b][ch]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(
                    d > 12.0,
                    "{style:?}: {} (mean {:?}, sd {:?}) and {} (mean {:?}, sd {:?}) are only {d:.1} apart",
                    CLASSES[a].name,
                    mean[a].map(|v| v.round()),
                    sd[a].map(|v| v.round()),
                    CLASSES[b].name,
                    mean[b].map(|v| v.round()),
                    sd[b].map(|v| v.round())
                );
            }
        }
        // What a search for the burning building relies on: fire is the reddest, brightest.
        let redness = |c: usize| mean[c][0] - 0.5 * (mean[c][1] + mean[c][2]);
        for &c in &present {
            if c != class::FIRE as usize {
                assert!(
                    redness(class::FIRE as usize) > redness(c) + 40.0,
                    "{style:?}: fire not redder than {}",
                    CLASSES[c].name
                );
            }
        }
    }
}

/// Many small worlds of every style, size and pixel size generate without error, keep
/// every footprint's ids consistent and give every pixel a class; a fire is refused, naming
/// --fires, only where there is no building to burn.
#[test]
fn many_seeds_and_sizes_generate() {
    let base = std::env::var("DIFFIPPO_TEST_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(100u64);
    for k in 0..36u64 {
        let style = STYLES[(k % 3) as usize];
        let size = [100.0, 180.0, 333.0, 640.0][(k / 3 % 4) as usize];
        let gsd = [1.0, 2.5, 0.8][(k / 12) as usize];
        let what = format!("seed {} {style:?} {size} m at {gsd}", base + k);
        let w = generate(&spec(base + k, style, size, gsd, 0)).unwrap_or_else(|e| panic!("{what}: {e}"));
        assert!(!w.classes.contains(&0), "{what}");
        let n = w.meta.buildings.len() as u16;
        assert!(w.instances.iter().all(|&v| v <= n), "{what}");
        match generate(&spec(base + k, style, size, gsd, 1)) {
            Ok(f) => {
                assert!(n >= 1, "{what}");
                assert_eq!(f.meta.burning.len(), 1, "{what}");
            }
            Err(e) => {
                assert_eq!(n, 0, "{what}: {e}");
                assert!(e.to_string().starts_with("fires:"), "{what}: {e}");
            }
        }
    }
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_diffippo-gpu"))
}

#[test]
fn cli_writes_the_files_and_refuses_bad_flags() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("town");
    let o = bin()
        .args([
            "world",
            "--seed",
            "3",
            "--style",
            "3",
            "--size-m",
            "400",
            "--fires",
            "2",
            "--gallery",
            "--json",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["width"], 400);
    assert_eq!(j["burning"].as_array().unwrap().len(), 2);
    let rgb = image::open(out.join("rgb.png")).unwrap();
    assert_eq!(rgb.color(), image::ColorType::Rgb8);
    let inst = image::open(out.join("instances.png")).unwrap();
    assert_eq!(inst.color(), image::ColorType::L16);
    assert!(rgb.width() == 400 && inst.width() == 400);
    // classes.png is indexed: raw pixel values are class ids, with the documented palette.
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(out.join("classes.png")).unwrap()));
    let mut r = dec.read_info().unwrap();
    let info = r.info();
    assert_eq!(info.color_type, png::ColorType::Indexed);
    let pal = info.palette.as_ref().unwrap().to_vec();
    assert_eq!(&pal[8 * 3..8 * 3 + 3], &CLASSES[8].rgb);
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    r.next_frame(&mut buf).unwrap();
    assert!(buf.iter().all(|&v| (1..CLASSES.len() as u8).contains(&v)));
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("world.json")).unwrap()).unwrap();
    assert_eq!(meta["metres_per_px"], 1.0);
    assert_eq!(meta["origin"], serde_json::json!([0.5, 399.5]));
    assert!(out.join("gallery.png").exists());
    // The truth belief for "building": the footprint share per cell, 256 x 256 by default.
    let b = diffippo_gpu::map::BeliefMap::load(&out.join("belief_buildings.npy")).unwrap();
    assert_eq!((b.height, b.width), (256, 256));
    assert_eq!(meta["belief_buildings"]["size"], 256);
    assert_eq!(meta["belief_buildings"]["metres_per_px"], 400.0 / 256.0);
    let inst = inst.to_luma16();
    let covered = inst.pixels().filter(|p| p.0[0] != 0).count() as f64 / (400.0 * 400.0);
    let mean = b.total() / (256.0 * 256.0);
    assert!((mean - covered).abs() < 5e-3, "belief mean {mean} vs footprint share {covered}");
    assert!(b.data.iter().all(|v| (0.0..=1.0).contains(v)));
    assert!(meta["buildings"].as_array().unwrap().len() > 3);

    let cases: &[(&[&str], &str)] = &[
        (&["--size-m", "0"], "--size-m"),
        (&["--size-m", "-5"], "--size-m"),
        (&["--gsd", "0"], "--gsd"),
        (&["--gsd", "-1"], "--gsd"),
        (&["--gsd", "NaN"], "--gsd"),
        (&["--gsd", "100"], "--gsd"),
        (&["--style", "4"], "--style"),
        (&["--fires", "100000"], "--fires"),
    ];
    for (args, flag) in cases {
        let bad = dir.path().join("bad");
        let o = bin().arg("world").args(*args).arg("--out").arg(&bad).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} was accepted");
        assert!(err.contains(flag), "{args:?}: error does not name {flag}: {err}");
        assert!(!bad.exists(), "{args:?}: output written despite the error");
    }
}
