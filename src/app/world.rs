//! A procedural town written to disk: the orthophoto, its ground truth and world.json.

use std::path::Path;

use serde::Serialize;

use crate::error::Result;
use crate::io::image::save_png;
use crate::world::{gallery, generate_with, progress_len, WorldSpec};

#[derive(Debug, Clone, Serialize)]
pub struct WorldReport {
    pub out: String,
    pub seed: u64,
    pub style: u8,
    pub style_name: &'static str,
    pub width: usize,
    pub height: usize,
    pub metres_per_px: f64,
    pub origin: [f64; 2],
    pub buildings: usize,
    pub burning: Vec<u32>,
    pub class_fractions: std::collections::BTreeMap<&'static str, f64>,
    pub generate_s: f64,
}

/// Generates the world of `spec` into `out`, with the truth belief of `belief_size` cells a
/// side (0: none) and, when `with_gallery`, gallery.png of each class.
pub fn world(spec: &WorldSpec, belief_size: usize, with_gallery: bool, out: &Path) -> Result<WorldReport> {
    let t0 = std::time::Instant::now();
    // A bar only for worlds that take a while (4 Mpx and up: a second or more here).
    let bands = progress_len(spec)?;
    let bar = if bands * bands >= 128 * 128 {
        crate::progress::bar(bands as u64, "bands")
    } else {
        indicatif::ProgressBar::hidden()
    };
    let world = generate_with(spec, &|| bar.inc(1))?.with_truth_belief(belief_size);
    bar.finish_and_clear();
    let generate_s = t0.elapsed().as_secs_f64();
    crate::io::staged(out, |dir| {
        world.write(dir)?;
        if with_gallery {
            save_png(&image::DynamicImage::ImageRgb8(gallery(&world, spec.seed)), &dir.join("gallery.png"))?;
        }
        Ok(())
    })?;
    let m = &world.meta;
    tracing::info!(seconds = generate_s, buildings = m.buildings.len(), burning = ?m.burning, out = %out.display(), "world written");
    Ok(WorldReport {
        out: out.display().to_string(),
        seed: m.seed,
        style: m.style,
        style_name: m.style_name,
        width: m.width,
        height: m.height,
        metres_per_px: m.metres_per_px,
        origin: m.origin,
        buildings: m.buildings.len(),
        burning: m.burning.clone(),
        class_fractions: m.class_fractions.clone(),
        generate_s,
    })
}
