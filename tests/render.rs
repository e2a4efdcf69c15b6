//! Snapshot tests of renders. `DIFFIPPO_UPDATE_SNAPSHOTS=1 cargo test --release --test render`
//! rewrites assets/snapshots/ (look at the PNGs before committing them).

use std::path::PathBuf;

use diffippo_gpu::belief::synthetic;
use diffippo_gpu::reference::visibility as twin;
use diffippo_gpu::render::{render_panels, RenderInput};
use diffippo_gpu::sensor::Sensor;
use diffippo_gpu::trajectory::{Pose, Trajectory, TrajectorySet};

fn snapshot(name: &str, img: &image::RgbImage) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/snapshots").join(name);
    if std::env::var("DIFFIPPO_UPDATE_SNAPSHOTS").is_ok_and(|v| v == "1") {
        img.save(&path).unwrap();
        eprintln!("rewrote {}", path.display());
        return;
    }
    let want = image::open(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (DIFFIPPO_UPDATE_SNAPSHOTS=1 writes it)", path.display()))
        .to_rgb8();
    assert_eq!(want.dimensions(), img.dimensions(), "{name}: size changed");
    // Tolerate last-bit colour differences from libm, not changed drawings.
    let mut off = 0usize;
    for (a, b) in want.pixels().zip(img.pixels()) {
        if a.0.iter().zip(b.0).any(|(x, y)| x.abs_diff(y) > 2) {
            off += 1;
        }
    }
    let total = (img.width() * img.height()) as usize;
    assert!(off * 1000 <= total, "{name}: {off} of {total} pixels differ from the snapshot");
}

fn scene() -> (diffippo_gpu::map::BeliefMap, TrajectorySet) {
    let mut belief = synthetic::gaussians(72, 96, 4, 3);
    for i in 0..10 {
        belief.data[30 * 96 + 40 + i] = f32::NAN; // a removed strip
    }
    let line = |id, y: f64, th: f64| Trajectory {
        id,
        poses: (0..20).map(|t| Pose::new(5.0 + 4.5 * t as f64, y + 0.6 * t as f64, th)).collect(),
    };
    (belief, TrajectorySet::new(vec![line(0, 15.0, 0.13), line(1, 50.0, 0.13)]))
}

/// The scene's render input (the image under the overlay panel when given), handed to `f`.
fn with_input<T>(overlay: Option<(&image::RgbImage, f64)>, f: impl FnOnce(&RenderInput) -> T) -> T {
    let (belief, trajs) = scene();
    let t: Vec<Vec<Pose>> = trajs.trajectories.iter().map(|t| t.poses.clone()).collect();
    let vis: Vec<f32> =
        twin::forward(&belief, &t, &Sensor::default()).union_map().into_iter().map(|v| v as f32).collect();
    f(&RenderInput {
        flown: None,
        height: belief.height,
        width: belief.width,
        belief: &belief.data,
        visibility: &vis,
        trajectories: &trajs,
        overlay,
        metres_per_px: Some(3.9),
        scale: 1.0,
    })
}

fn render(with_image: bool) -> image::RgbImage {
    let rgb = image::RgbImage::from_fn(96, 72, |x, y| image::Rgb([(x * 2) as u8, (y * 3) as u8, 90]));
    with_input(with_image.then_some((&rgb, 0.6)), |input| render_panels(input).unwrap())
}

#[test]
fn three_panel_render_matches_snapshot() {
    snapshot("render_panels.png", &render(false));
}

#[test]
fn overlay_render_matches_snapshot() {
    let img = render(true);
    snapshot("render_overlay.png", &img);
    // the overlay panel blends: neither the plain colour map nor the image alone
    assert_ne!(img, render(false));
}

#[test]
fn trajectory_colours_are_distinct() {
    let c: Vec<[u8; 3]> = (0..10).map(diffippo_gpu::render::traj_colour).collect();
    for i in 0..10 {
        for j in 0..i {
            assert_ne!(c[i], c[j]);
        }
    }
}

#[test]
fn benchmark_plot_matches_snapshot() {
    use diffippo_gpu::eval::plot::{image, mean_ci, Plot, Series};
    type MeanCi = (f64, (f64, f64));
    let per_k = |base: f64| -> Vec<(f64, MeanCi)> {
        [1.0, 3.0, 5.0]
            .iter()
            .map(|&k| (k, mean_ci(&[base + 0.08 * k, base + 0.1 * k, base + 0.05 * k + 0.03])))
            .collect()
    };
    let series = |name: &str, base: f64| {
        let s = per_k(base);
        Series {
            name: name.into(),
            points: s.iter().map(|(k, (m, _))| (*k, *m)).collect(),
            intervals: Some(s.iter().map(|(_, (_, i))| *i).collect()),
            line: true,
        }
    };
    let plot = Plot {
        title: "Team detection by team size (mean over maps, 95 % interval)".into(),
        x_label: "drones".into(),
        y_label: "union P_det".into(),
        series: vec![series("tigris", 0.3), series("lawnmower", 0.1)],
        integer_x: true,
    };
    snapshot("plot_detection_vs_drones.png", &image(&plot, 1.0).unwrap());
}

/// The SVG figure (`render --format svg`): its vector part (paths, markers, text, legend,
/// scale bar, clips) matches the snapshot assets/snapshots/render_panels.svg, its raster
/// layer is the PNG render's maps (the same pixels wherever no vector is drawn), and every
/// clip it references is defined.
#[test]
fn svg_render_matches_snapshot_and_the_png() {
    use base64::Engine as _;
    let (svg, png) = with_input(None, |input| {
        (diffippo_gpu::render::render_panels_svg(input).unwrap(), render_panels(input).unwrap())
    });
    let start = svg.find("base64,").expect("an embedded raster") + 7;
    let end = start + svg[start..].find('"').unwrap();
    let raster = image::load_from_memory(&base64::engine::general_purpose::STANDARD.decode(&svg[start..end]).unwrap())
        .unwrap()
        .to_rgb8();
    assert_eq!(raster.dimensions(), png.dimensions());
    let same = raster.pixels().zip(png.pixels()).filter(|(a, b)| a == b).count();
    let total = (png.width() * png.height()) as usize;
    assert!(same * 100 >= total * 80, "only {same} of {total} raster pixels are the PNG's");
    assert_ne!(raster, png, "the vectors are not in the raster layer");
    for k in 0.. {
        let url = format!("url(#clip{k})");
        if !svg.contains(&url) {
            break;
        }
        assert!(svg.contains(&format!("<clipPath id=\"clip{k}\">")), "{url} undefined");
    }
    for label in [">drone 1<", ">drone 2<", ">100 m<", ">belief left after observation<", ">removed cells<", ">N<"] {
        assert!(svg.contains(label), "no {label} in the SVG");
    }
    assert!(svg.matches("<polyline").count() >= 6, "each drone's path in each panel");
    let vectors = format!("{}{}", &svg[..start], &svg[end..]);
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/snapshots/render_panels.svg");
    if std::env::var("DIFFIPPO_UPDATE_SNAPSHOTS").is_ok_and(|v| v == "1") {
        std::fs::write(&path, &vectors).unwrap();
        return;
    }
    let want = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (DIFFIPPO_UPDATE_SNAPSHOTS=1 writes it)", path.display()));
    assert_eq!(vectors, want, "the SVG's vector part changed (DIFFIPPO_UPDATE_SNAPSHOTS=1 rewrites the snapshot)");
}
