//! Procedural aerial worlds: a town seen from a satellite (terrain, roads, buildings with
//! shadows, trees, vehicles, parking lots) with N burning buildings, and its ground truth
//! (class map, building instance map, world.json with every footprint in metres).
//!
//! Deterministic by construction: the layout comes from one ChaCha8 stream, textures from
//! integer-hash noise, and the few transcendental functions from `libm` (pure Rust), so
//! the same seed and style give the same bytes on every machine and for any thread count.
//! It runs on the CPU: GPUs are free to fuse and approximate float operations, which
//! would break byte-for-byte reproducibility across adapters, and the CPU already renders
//! a 1 km world well inside the time budget (see BENCHMARKS.md).

mod geom;
mod layout;
pub mod noise;
mod raster;

use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::io::atomic_write;

pub use layout::class;

/// The three town styles, like the paper's three towns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Style {
    /// Dense centre: perimeter blocks of mid-rise buildings, courtyards, squares.
    Dense,
    /// Suburb: detached houses with gardens, pools and street trees.
    Suburb,
    /// Industrial area: warehouses with metal roofs, parking lots and yards.
    Industrial,
}

impl Style {
    pub fn from_number(n: u8) -> Option<Style> {
        match n {
            1 => Some(Style::Dense),
            2 => Some(Style::Suburb),
            3 => Some(Style::Industrial),
            _ => None,
        }
    }
    pub fn number(self) -> u8 {
        match self {
            Style::Dense => 1,
            Style::Suburb => 2,
            Style::Industrial => 3,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Style::Dense => "dense centre",
            Style::Suburb => "suburb",
            Style::Industrial => "industrial",
        }
    }
}

/// One class of the class map.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ClassInfo {
    pub id: u8,
    pub name: &'static str,
    /// Palette colour in classes.png.
    pub rgb: [u8; 3],
}

/// The class palette (classes.png is an indexed PNG: pixel value = id, palette = rgb).
pub const CLASSES: [ClassInfo; 12] = [
    ClassInfo { id: 0, name: "none", rgb: [0, 0, 0] },
    ClassInfo { id: 1, name: "grass", rgb: [120, 200, 80] },
    ClassInfo { id: 2, name: "field", rgb: [230, 210, 90] },
    ClassInfo { id: 3, name: "tree", rgb: [20, 110, 40] },
    ClassInfo { id: 4, name: "bare_soil", rgb: [160, 110, 70] },
    ClassInfo { id: 5, name: "water", rgb: [40, 100, 220] },
    ClassInfo { id: 6, name: "road", rgb: [60, 60, 60] },
    ClassInfo { id: 7, name: "pavement", rgb: [170, 170, 170] },
    ClassInfo { id: 8, name: "building", rgb: [200, 40, 40] },
    ClassInfo { id: 9, name: "vehicle", rgb: [0, 220, 255] },
    ClassInfo { id: 10, name: "fire", rgb: [255, 160, 0] },
    ClassInfo { id: 11, name: "smoke", rgb: [230, 200, 255] },
];

/// What to generate.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct WorldSpec {
    pub seed: u64,
    /// Side of the square world in metres.
    pub size_m: f64,
    /// Ground sampling distance: metres per pixel.
    pub gsd: f64,
    pub style: Style,
    /// Burning buildings.
    pub fires: usize,
}

pub const MAX_PIXELS: usize = 8192;
pub const MIN_PIXELS: usize = 32;

impl WorldSpec {
    /// Checks the flags and returns the image side in pixels.
    pub fn validate(&self) -> Result<usize> {
        if !(self.size_m.is_finite() && self.size_m > 0.0) {
            return Err(Error::invalid("size_m", format!("must be a positive number of metres, got {}", self.size_m)));
        }
        if !(self.gsd.is_finite() && self.gsd > 0.0) {
            return Err(Error::invalid(
                "gsd",
                format!("must be a positive number of metres per pixel, got {}", self.gsd),
            ));
        }
        if !(100.0..=20_000.0).contains(&self.size_m) {
            return Err(Error::invalid("size_m", format!("{} m is outside 100 to 20000 m", self.size_m)));
        }
        let px = (self.size_m / self.gsd).round();
        if !(MIN_PIXELS as f64..=MAX_PIXELS as f64).contains(&px) {
            return Err(Error::invalid(
                "gsd",
                format!(
                    "size_m {} at gsd {} gives {px} px per side; allowed {MIN_PIXELS} to {MAX_PIXELS}",
                    self.size_m, self.gsd
                ),
            ));
        }
        if !(0.25..=10.0).contains(&self.gsd) {
            return Err(Error::invalid("gsd", format!("{} m/px is outside 0.25 to 10", self.gsd)));
        }
        Ok(px as usize)
    }
}

/// A building as world.json reports it.
#[derive(Debug, Clone, Serialize)]
pub struct BuildingInfo {
    /// Value of its pixels in instances.png (1-based).
    pub id: u32,
    /// Footprint polygon, ENU metres (x east, y north), counter-clockwise.
    pub footprint: Vec<[f64; 2]>,
    pub centroid: [f64; 2],
    pub area_m2: f64,
    pub height_m: f64,
    pub roof: &'static str,
    pub burning: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct FireInfo {
    pub building: u32,
    /// Where the fire burns hottest, ENU metres.
    pub source: [f64; 2],
    pub radius_m: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Files {
    pub image: &'static str,
    pub classes: &'static str,
    pub instances: &'static str,
}

/// The ground-truth belief for the query "building": the share of each cell covered by
/// building footprints, on a coarser grid (the planners' 256 x 256 by default).
#[derive(Debug, Clone, Serialize)]
pub struct TruthBelief {
    pub file: &'static str,
    pub size: usize,
    pub metres_per_px: f64,
    /// ENU metres of the centre of cell (0, 0).
    pub origin: [f64; 2],
}

/// world.json.
#[derive(Debug, Clone, Serialize)]
pub struct WorldMeta {
    pub format: &'static str,
    pub seed: u64,
    pub style: u8,
    pub style_name: &'static str,
    pub width: usize,
    pub height: usize,
    pub size_m: f64,
    pub metres_per_px: f64,
    /// ENU metres of the centre of pixel (row 0, column 0): world x = origin[0] + col *
    /// metres_per_px, world y = origin[1] - row * metres_per_px (the grid frame of DESIGN.md).
    pub origin: [f64; 2],
    pub sun_azimuth_deg: f64,
    pub sun_elevation_deg: f64,
    /// Direction the smoke drifts towards, degrees clockwise from north.
    pub wind_towards_deg: f64,
    pub files: Files,
    /// Present when a truth belief was asked for (`--belief-size`, default 256).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub belief_buildings: Option<TruthBelief>,
    pub classes: Vec<ClassInfo>,
    /// Share of pixels per class name.
    pub class_fractions: std::collections::BTreeMap<&'static str, f64>,
    pub burning: Vec<u32>,
    pub fires: Vec<FireInfo>,
    pub buildings: Vec<BuildingInfo>,
}

/// A generated world: the orthophoto, its class and instance maps, and the metadata.
pub struct World {
    pub width: usize,
    pub height: usize,
    /// Row-major RGB, 8 bits per channel.
    pub rgb: Vec<u8>,
    /// Row-major class ids (see [`CLASSES`]).
    pub classes: Vec<u8>,
    /// Row-major building ids (0 = no building).
    pub instances: Vec<u16>,
    pub meta: WorldMeta,
}

fn r3(x: f32) -> f64 {
    (x as f64 * 1000.0).round() / 1000.0
}

/// Generates a world. Errors name the flag at fault.
pub fn generate(spec: &WorldSpec) -> Result<World> {
    generate_with(spec, &|| {})
}

/// How many times [`generate_with`] calls its `tick` for this spec (one per band of rows).
pub fn progress_len(spec: &WorldSpec) -> Result<usize> {
    Ok(raster::bands(spec.validate()?))
}

/// [`generate`], calling `tick` as each band of rows is rendered (for a progress bar).
pub fn generate_with(spec: &WorldSpec, tick: &(dyn Fn() + Sync)) -> Result<World> {
    let px = spec.validate()?;
    let size = (px as f64 * spec.gsd) as f32;
    let scene = layout::build(spec.seed, spec.style, size, spec.fires).map_err(|m| Error::invalid("fires", m))?;
    let gsd = spec.gsd as f32;
    let r = raster::render(&scene, px, gsd, tick);
    let enu = |p: geom::P2| [r3(p[0]), r3(size - p[1])];
    let buildings: Vec<BuildingInfo> = scene
        .buildings
        .iter()
        .enumerate()
        .map(|(i, b)| {
            // Counter-clockwise in ENU is clockwise in u-v (v points south).
            let mut pts = b.outline.clone();
            let signed: f32 = (0..pts.len())
                .map(|k| {
                    let (p, q) = (pts[k], pts[(k + 1) % pts.len()]);
                    p[0] * q[1] - q[0] * p[1]
                })
                .sum();
            if signed > 0.0 {
                pts.reverse();
            }
            let n = pts.len() as f32;
            let c = pts.iter().fold([0.0, 0.0], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n]);
            BuildingInfo {
                id: i as u32 + 1,
                footprint: pts.into_iter().map(enu).collect(),
                centroid: enu(c),
                area_m2: r3(b.area()),
                height_m: r3(b.height),
                roof: b.roof.name(),
                burning: b.burning,
            }
        })
        .collect();
    let mut counts = [0usize; CLASSES.len()];
    for &c in &r.class {
        counts[c as usize] += 1;
    }
    let total = r.class.len() as f64;
    let class_fractions =
        CLASSES.iter().skip(1).map(|c| (c.name, (counts[c.id as usize] as f64 / total * 1e6).round() / 1e6)).collect();
    let fires = scene
        .fires
        .iter()
        .map(|f| FireInfo { building: f.building as u32 + 1, source: enu(f.src), radius_m: r3(f.radius) })
        .collect();
    let meta = WorldMeta {
        format: "diffippo-world/1",
        seed: spec.seed,
        style: spec.style.number(),
        style_name: spec.style.name(),
        width: px,
        height: px,
        size_m: px as f64 * spec.gsd,
        metres_per_px: spec.gsd,
        origin: [0.5 * spec.gsd, (px as f64 - 0.5) * spec.gsd],
        sun_azimuth_deg: r3(scene.sun_azimuth_deg),
        sun_elevation_deg: r3(scene.sun_elev.to_degrees()),
        wind_towards_deg: r3(scene.wind_towards_deg),
        files: Files { image: "rgb.png", classes: "classes.png", instances: "instances.png" },
        belief_buildings: None,
        classes: CLASSES.to_vec(),
        class_fractions,
        burning: scene.fires.iter().map(|f| f.building as u32 + 1).collect(),
        fires,
        buildings,
    };
    Ok(World { width: px, height: px, rgb: r.rgb, classes: r.class, instances: r.instance, meta })
}

fn png_bytes(
    w: usize,
    h: usize,
    colour: png::ColorType,
    depth: png::BitDepth,
    palette: Option<Vec<u8>>,
    data: &[u8],
) -> std::io::Result<Vec<u8>> {
    let mut buf = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut buf, w as u32, h as u32);
        enc.set_color(colour);
        enc.set_depth(depth);
        enc.set_compression(png::Compression::Fast);
        if let Some(p) = palette {
            enc.set_palette(p);
        }
        let mut wr = enc.write_header().map_err(std::io::Error::other)?;
        wr.write_image_data(data).map_err(std::io::Error::other)?;
        wr.finish().map_err(std::io::Error::other)?;
    }
    Ok(buf)
}

impl World {
    /// The encoded files: (name, bytes), in the order they are written.
    pub fn encode(&self) -> Result<Vec<(&'static str, Vec<u8>)>> {
        let (w, h) = (self.width, self.height);
        let io = |e: std::io::Error| Error::invalid("world", format!("PNG encoding failed: {e}"));
        let rgb = png_bytes(w, h, png::ColorType::Rgb, png::BitDepth::Eight, None, &self.rgb).map_err(io)?;
        let palette: Vec<u8> = CLASSES.iter().flat_map(|c| c.rgb).collect();
        let cls =
            png_bytes(w, h, png::ColorType::Indexed, png::BitDepth::Eight, Some(palette), &self.classes).map_err(io)?;
        let inst_be: Vec<u8> = self.instances.iter().flat_map(|v| v.to_be_bytes()).collect();
        let inst = png_bytes(w, h, png::ColorType::Grayscale, png::BitDepth::Sixteen, None, &inst_be).map_err(io)?;
        let mut json =
            serde_json::to_vec_pretty(&self.meta).map_err(|e| Error::invalid("world.json", e.to_string()))?;
        json.push(b'\n');
        Ok(vec![("rgb.png", rgb), ("classes.png", cls), ("instances.png", inst), ("world.json", json)])
    }

    /// Writes rgb.png, classes.png, instances.png and world.json into `dir` (created if
    /// needed); each file appears whole or not at all.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let files = self.encode()?;
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        if let Some(t) = &self.meta.belief_buildings {
            let b = self.building_belief(t.size);
            crate::io::npy::write_npy_f32(&dir.join(t.file), &[t.size as u64, t.size as u64], &b)?;
        }
        for (name, bytes) in files {
            atomic_write(&dir.join(name), |w| w.write_all(&bytes))?;
        }
        Ok(())
    }

    /// The share of each of `cells` x `cells` cells covered by buildings (instance map),
    /// row-major; pixel (r, c) falls in cell (r cells / H, c cells / W).
    pub fn building_belief(&self, cells: usize) -> Vec<f32> {
        let (w, h) = (self.width, self.height);
        let mut hit = vec![0u32; cells * cells];
        let mut all = vec![0u32; cells * cells];
        for r in 0..h {
            let cr = r * cells / h;
            for c in 0..w {
                let k = cr * cells + c * cells / w;
                all[k] += 1;
                hit[k] += (self.instances[r * w + c] != 0) as u32;
            }
        }
        hit.iter().zip(&all).map(|(&a, &n)| if n == 0 { 0.0 } else { a as f32 / n as f32 }).collect()
    }

    /// Asks for `belief_buildings.npy` at `cells` x `cells` (0 = none); call before `write`.
    pub fn with_truth_belief(mut self, cells: usize) -> World {
        if cells == 0 {
            self.meta.belief_buildings = None;
            return self;
        }
        let cells = if cells > self.width {
            tracing::warn!(
                cells,
                width = self.width,
                "the truth belief is finer than the image; using one cell per pixel"
            );
            self.width
        } else {
            cells
        };
        let mpp = self.meta.size_m / cells as f64;
        self.meta.belief_buildings = Some(TruthBelief {
            file: "belief_buildings.npy",
            size: cells,
            metres_per_px: mpp,
            origin: [0.5 * mpp, self.meta.size_m - 0.5 * mpp],
        });
        self
    }
}

/// A labelled contact sheet: for each class present, up to six 64 x 64 crops centred on
/// places where that class dominates (the picks are seeded, spread over the image).
pub fn gallery(world: &World, seed: u64) -> image::RgbImage {
    use crate::render::{draw_text, Canvas};
    const CROP: usize = 64;
    const PER_ROW: usize = 6;
    const LABEL: usize = 110;
    let (w, h) = (world.width, world.height);
    let stride = 16;
    let mut rows: Vec<(&ClassInfo, Vec<(usize, usize)>)> = Vec::new();
    for info in CLASSES.iter().skip(1) {
        // Small things (vehicles, fire) dominate small windows only.
        let (win, need) = match info.id {
            class::VEHICLE | class::FIRE => (8, 0.35),
            class::ROAD | class::PAVEMENT | class::BUILDING => (8, 0.9),
            class::SMOKE | class::WATER => (32, 0.6),
            _ => (32, 0.8),
        };
        let mut cands = Vec::new();
        let mut i = win / 2;
        while i + win / 2 < h {
            let mut j = win / 2;
            while j + win / 2 < w {
                let mut n = 0;
                for y in i - win / 2..i + win / 2 {
                    for x in j - win / 2..j + win / 2 {
                        n += (world.classes[y * w + x] == info.id) as usize;
                    }
                }
                if n as f64 >= need * (win * win) as f64
                    && i >= CROP / 2
                    && j >= CROP / 2
                    && i + CROP / 2 <= h
                    && j + CROP / 2 <= w
                {
                    cands.push((i, j));
                }
                j += if win == 8 { 4 } else { stride };
            }
            i += if win == 8 { 4 } else { stride };
        }
        if cands.is_empty() {
            continue;
        }
        // Seeded picks in random order, each at least a crop away from the ones before (then
        // closer ones if the class is rare), so a row shows the class in several places.
        use rand::seq::SliceRandom;
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ ((info.id as u64) << 32));
        cands.shuffle(&mut rng);
        let mut picks: Vec<(usize, usize)> = Vec::new();
        for min_d in [CROP, CROP / 4, 0] {
            for &c in &cands {
                if picks.len() == PER_ROW {
                    break;
                }
                let far = picks.iter().all(|p| p.0.abs_diff(c.0).max(p.1.abs_diff(c.1)) >= min_d.max(1));
                if far {
                    picks.push(c);
                }
            }
        }
        rows.push((info, picks));
    }
    let gap = 4;
    let cw = (LABEL + PER_ROW * (CROP + gap)) as u32;
    let ch = (rows.len().max(1) * (CROP + gap) + gap) as u32;
    let mut canvas = Canvas::new(cw, ch, [24, 24, 24]);
    for (r, (info, picks)) in rows.iter().enumerate() {
        let y0 = gap + r * (CROP + gap);
        for dy in 0..12 {
            for dx in 0..12 {
                canvas.put((4 + dx) as u32, (y0 + 4 + dy) as u32, info.rgb);
            }
        }
        draw_text(&mut canvas, 20, (y0 + 6) as u32, info.name, [230, 230, 230]);
        for (k, &(ci, cj)) in picks.iter().enumerate() {
            let x0 = LABEL + k * (CROP + gap);
            for y in 0..CROP {
                for x in 0..CROP {
                    let (sy, sx) = (ci - CROP / 2 + y, cj - CROP / 2 + x);
                    let o = (sy * w + sx) * 3;
                    canvas.put((x0 + x) as u32, (y0 + y) as u32, [world.rgb[o], world.rgb[o + 1], world.rgb[o + 2]]);
                }
            }
        }
    }
    canvas.into_image()
}
