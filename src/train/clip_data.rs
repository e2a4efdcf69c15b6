//! Training data for the project's own CLIP (issue 25): procedural towns cut into windows as
//! the belief generator cuts an image (224 px at stride 112, the last row and column flush
//! with the border), each window resampled to the model's input as the crop kernel resamples
//! it, with captions written from the town's exact ground truth.
//!
//! Captions are built from *concepts*: a predicate on a window's ground truth (class
//! fractions, fire pixels, the town's style) and several phrasings. Every window stores the
//! set of concepts true for it, every caption the set it names, so a contrastive loss can
//! tell all the windows a caption is true for (a caption is positive for a window when the
//! window has every concept the caption names), not only the window it was written for:
//! "trees" fits most windows of a suburb. A window with no concept gets its dominant class's.
//!
//! One town per index, seeded from the run seed and the index, so shards of a run make
//! exactly the towns (and bytes) of the unsharded run. Per town: `town_NNNNNN.png` (the
//! windows as a grid of `res` x `res` tiles, row-major as the windows lie) and
//! `town_NNNNNN.json` (origins, class fractions, concepts, captions), written atomically;
//! `params.json` records what the directory was made with, and a run with other parameters
//! refuses to resume into it.

use std::path::{Path, PathBuf};

use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::dataset::Shard;
use crate::error::{Error, Result};
use crate::io::atomic_write;
use crate::seeds::map_seed;
use crate::world::{Style, WorldSpec, CLASSES};

/// Bumped whenever the concepts, their thresholds or the caption grammar change: a directory
/// made under another version is refused rather than mixed.
pub const CAPTION_VERSION: u32 = 1;

/// Class ids of `world::CLASSES` the predicates read.
mod id {
    pub const GRASS: usize = 1;
    pub const FIELD: usize = 2;
    pub const TREE: usize = 3;
    pub const SOIL: usize = 4;
    pub const WATER: usize = 5;
    pub const ROAD: usize = 6;
    pub const PAVEMENT: usize = 7;
    pub const BUILDING: usize = 8;
    pub const VEHICLE: usize = 9;
    pub const FIRE: usize = 10;
    pub const SMOKE: usize = 11;
}

/// What a window's predicates see.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct WindowTruth {
    /// Top-left pixel of the window in the town image.
    pub origin: [usize; 2],
    /// Share of the window's pixels per class id (`world::CLASSES` order).
    pub fractions: Vec<f32>,
    /// Fire pixels in the window.
    pub fire_px: usize,
    /// Largest share of one burning building's footprint inside the window.
    pub burning_share: f32,
    /// Bit i: concept i holds (see [`CONCEPTS`]).
    pub concepts: u32,
    pub captions: Vec<Caption>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Caption {
    pub text: String,
    /// The concepts the caption names (a subset of its window's).
    pub concepts: u32,
}

/// A concept: its name, phrasings, and when it holds.
pub struct Concept {
    pub name: &'static str,
    pub phrasings: &'static [&'static str],
    holds: fn(&WindowTruth, Style) -> bool,
    /// The class whose dominance stands in when no concept holds.
    fallback_class: Option<usize>,
}

fn f(w: &WindowTruth, c: usize) -> f32 {
    w.fractions[c]
}

/// The concepts, in bit order. The phrasings never say "house on fire": that phrasing is
/// held out to test that the model generalises beyond its captions.
pub const CONCEPTS: &[Concept] = &[
    Concept {
        name: "fire",
        phrasings: &[
            "a burning building",
            "a building burning",
            "a fire",
            "fire and smoke",
            "flames and smoke on a roof",
            "a building with a fire",
            "smoke rising from a fire",
            "a burning roof",
        ],
        holds: |w, _| w.fire_px >= 8 || w.burning_share >= 0.5,
        fallback_class: None,
    },
    Concept {
        name: "smoke",
        phrasings: &["smoke", "a plume of smoke", "drifting smoke"],
        holds: |w, _| f(w, id::SMOKE) >= 0.03,
        fallback_class: Some(id::SMOKE),
    },
    Concept {
        name: "trees",
        phrasings: &["trees", "a forest", "a wooded area", "tree canopy", "woodland"],
        holds: |w, _| f(w, id::TREE) >= 0.2,
        fallback_class: Some(id::TREE),
    },
    Concept {
        name: "road",
        phrasings: &["a road", "a street", "roads", "an asphalt road"],
        holds: |w, _| f(w, id::ROAD) >= 0.08,
        fallback_class: Some(id::ROAD),
    },
    Concept {
        name: "buildings",
        phrasings: &["buildings", "rooftops", "a built-up area", "roofs"],
        holds: |w, _| f(w, id::BUILDING) >= 0.2,
        fallback_class: Some(id::BUILDING),
    },
    Concept {
        name: "houses",
        phrasings: &["houses", "detached houses with gardens", "a residential street", "homes"],
        holds: |w, s| s == Style::Suburb && f(w, id::BUILDING) >= 0.08,
        fallback_class: None,
    },
    Concept {
        name: "warehouses",
        phrasings: &["warehouses", "industrial buildings", "metal roofs of warehouses", "a factory"],
        holds: |w, s| s == Style::Industrial && f(w, id::BUILDING) >= 0.15,
        fallback_class: None,
    },
    Concept {
        name: "apartments",
        phrasings: &["apartment blocks", "city blocks", "a dense city centre", "mid-rise buildings"],
        holds: |w, s| s == Style::Dense && f(w, id::BUILDING) >= 0.2,
        fallback_class: None,
    },
    Concept {
        name: "cars",
        phrasings: &["cars", "parked cars", "vehicles"],
        holds: |w, _| f(w, id::VEHICLE) >= 0.02,
        fallback_class: Some(id::VEHICLE),
    },
    Concept {
        name: "parking",
        phrasings: &["a parking lot full of cars", "a car park", "a parking lot"],
        holds: |w, _| f(w, id::VEHICLE) >= 0.03 && f(w, id::PAVEMENT) >= 0.15,
        fallback_class: None,
    },
    Concept {
        name: "field",
        phrasings: &["a field", "farmland", "crops", "an open field"],
        holds: |w, _| f(w, id::FIELD) >= 0.3,
        fallback_class: Some(id::FIELD),
    },
    Concept {
        name: "grass",
        phrasings: &["grass", "a lawn", "a park", "a meadow"],
        holds: |w, _| f(w, id::GRASS) >= 0.35,
        fallback_class: Some(id::GRASS),
    },
    Concept {
        name: "water",
        phrasings: &["a lake", "water", "a pond"],
        holds: |w, _| f(w, id::WATER) >= 0.1,
        fallback_class: Some(id::WATER),
    },
    Concept {
        name: "soil",
        phrasings: &["bare soil", "a dirt lot", "bare ground"],
        holds: |w, _| f(w, id::SOIL) >= 0.25,
        fallback_class: Some(id::SOIL),
    },
    Concept {
        name: "pavement",
        phrasings: &["a paved square", "pavement", "a plaza", "concrete"],
        holds: |w, _| f(w, id::PAVEMENT) >= 0.3,
        fallback_class: Some(id::PAVEMENT),
    },
];

/// The index of the concept named `name`.
pub fn concept(name: &str) -> Option<usize> {
    CONCEPTS.iter().position(|c| c.name == name)
}

const TEMPLATES: &[&str] = &[
    "{}",
    "an aerial photo of {}",
    "a satellite image of {}",
    "{} seen from above",
    "a drone photo of {}",
    "an overhead view of {}",
];
const JOINS: &[&str] = &["{} and {}", "{} next to {}", "{} with {}", "{} near {}"];

/// The concepts of a window: those whose predicate holds, or else its dominant class's.
pub fn concepts_of(w: &WindowTruth, style: Style) -> u32 {
    let mut mask = 0u32;
    for (i, c) in CONCEPTS.iter().enumerate() {
        if (c.holds)(w, style) {
            mask |= 1 << i;
        }
    }
    if mask == 0 {
        let best = CONCEPTS
            .iter()
            .enumerate()
            .filter_map(|(i, c)| c.fallback_class.map(|k| (i, w.fractions[k])))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((i, _)) = best {
            mask = 1 << i;
        }
    }
    mask
}

/// `n` captions of a window with concepts `mask`: one or two of its concepts (the fire first
/// and most often where it burns), phrased and set in a template.
pub fn captions(mask: u32, n: usize, rng: &mut ChaCha8Rng) -> Vec<Caption> {
    let have: Vec<usize> = (0..CONCEPTS.len()).filter(|i| mask & (1 << i) != 0).collect();
    if have.is_empty() {
        return Vec::new();
    }
    let fire = concept("fire").expect("the fire concept exists");
    (0..n)
        .map(|_| {
            let first = if have.contains(&fire) && rng.random_bool(0.85) { fire } else { *have.choose(rng).unwrap() };
            let mut names = vec![first];
            if have.len() > 1 && rng.random_bool(0.5) {
                let rest: Vec<usize> = have.iter().copied().filter(|&i| i != first).collect();
                names.push(*rest.choose(rng).unwrap());
            }
            fn phrase(i: usize, rng: &mut ChaCha8Rng) -> &'static str {
                CONCEPTS[i].phrasings.choose(rng).unwrap()
            }
            let body = match names[..] {
                [a] => phrase(a, rng).to_string(),
                [a, b] => {
                    let (pa, pb) = (phrase(a, rng), phrase(b, rng));
                    JOINS.choose(rng).unwrap().replacen("{}", pa, 1).replacen("{}", pb, 1)
                }
                _ => unreachable!("one or two concepts"),
            };
            let text = TEMPLATES.choose(rng).unwrap().replace("{}", &body);
            Caption { text, concepts: names.iter().fold(0, |m, &i| m | (1 << i)) }
        })
        .collect()
}

/// Whether a caption naming `caption` concepts is true of a window with `window` concepts.
pub fn positive(caption: u32, window: u32) -> bool {
    caption & !window == 0
}

/// What a run makes; `params.json` of its directory.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ClipDataParams {
    pub caption_version: u32,
    pub towns: usize,
    pub seed: u64,
    pub size_m: f64,
    pub gsd: f64,
    pub window: usize,
    pub stride: usize,
    /// Side of each stored window (the crop kernel's resampling of the window).
    pub res: usize,
    pub captions_per_window: usize,
}

pub struct ClipDataSpec {
    pub params: ClipDataParams,
    pub out: PathBuf,
    pub shard: Option<Shard>,
}

/// One town's style and number of burning buildings: the styles in turn, 1-3 fires.
pub fn town_recipe(seed: u64, index: usize) -> (u64, Style, usize) {
    let s = map_seed(seed, index);
    let style = Style::from_number(1 + (index % 3) as u8).expect("styles 1-3 exist");
    (s, style, 1 + (s % 3) as usize)
}

impl ClipDataParams {
    /// The params.json of a `clip-dataset` directory.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join("params.json");
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        serde_json::from_str(&text).map_err(|e| Error::format(&path, e.to_string()))
    }
}

impl ClipDataSpec {
    pub fn validate(&self) -> Result<()> {
        let p = &self.params;
        if p.towns == 0 {
            return Err(Error::invalid("towns", "must be at least 1"));
        }
        if !(8..=1024).contains(&p.res) {
            return Err(Error::invalid("res", format!("{} is not in 8..=1024", p.res)));
        }
        if p.window < 8 || p.stride == 0 {
            return Err(Error::invalid("window", "the window must be at least 8 px and the stride positive"));
        }
        if !(1..=32).contains(&p.captions_per_window) {
            return Err(Error::invalid("captions", format!("{} is not in 1..=32", p.captions_per_window)));
        }
        let px = WorldSpec { seed: 0, size_m: p.size_m, gsd: p.gsd, style: Style::Dense, fires: 1 }.validate()?;
        if p.window > px {
            return Err(Error::invalid("window", format!("{} px is larger than the {px} px town", p.window)));
        }
        Ok(())
    }

    pub fn indices(&self) -> Vec<usize> {
        let s = self.shard.unwrap_or(Shard { index: 0, count: 1 });
        (s.index..self.params.towns).step_by(s.count).collect()
    }

    pub fn name(index: usize) -> String {
        format!("town_{index:06}")
    }

    /// Refuses a directory made with other parameters (the message names the first that
    /// differs); records them in a new one.
    pub fn claim_directory(&self) -> Result<()> {
        std::fs::create_dir_all(&self.out).map_err(|e| Error::io(&self.out, e))?;
        let path = self.out.join("params.json");
        if path.exists() {
            let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
            let old: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| Error::format(&path, e.to_string()))?;
            let new = serde_json::to_value(&self.params).expect("the parameters serialise");
            for (k, v) in new.as_object().expect("an object") {
                if old.get(k) != Some(v) {
                    return Err(Error::invalid(
                        "out",
                        format!(
                            "{} was made with {k} = {}, not {v}; use another --out or the same parameters",
                            self.out.display(),
                            old.get(k).map_or("nothing".to_string(), |x| x.to_string())
                        ),
                    ));
                }
            }
            return Ok(());
        }
        let text = serde_json::to_string_pretty(&self.params).expect("the parameters serialise");
        atomic_write(&path, |w| w.write_all(text.as_bytes()))
    }

    /// Whether town `index` is complete: its JSON parses with the right number of windows
    /// and its PNG has the size they need (a truncated file counts as missing).
    pub fn done(&self, index: usize) -> bool {
        load_town(&self.out, index, &self.params).is_ok()
    }
}

/// A town's windows as written: the truth of each and the resampled pixels (3, res, res),
/// RGB bytes.
pub struct Town {
    pub index: usize,
    pub style: Style,
    pub windows: Vec<WindowTruth>,
    pub pixels: Vec<Vec<u8>>,
}

#[derive(Serialize, Deserialize)]
struct TownFile {
    index: usize,
    seed: u64,
    style: u8,
    fires: usize,
    /// Windows per row and per column of the grid.
    grid: [usize; 2],
    windows: Vec<WindowTruth>,
}

/// Makes town `index` of a run with `p` (pure: the same bytes every time).
pub fn make_town(p: &ClipDataParams, index: usize) -> Result<(Town, [usize; 2], u64, usize)> {
    let (seed, style, fires) = town_recipe(p.seed, index);
    let w = crate::world::generate(&WorldSpec { seed, size_m: p.size_m, gsd: p.gsd, style, fires })?;
    let (h, wd) = (w.height, w.width);
    let origins = crate::belief::openvocab::windows(h, wd, p.window, p.stride);
    let cols = origins.iter().filter(|o| o.1 == 0).count();
    let grid = [cols, origins.len() / cols];
    let rgb: Vec<f32> = w.rgb.iter().map(|&v| v as f32).collect();
    // building pixel counts, for the share of a burning one inside a window
    let mut area = vec![0usize; w.meta.buildings.len() + 1];
    for &i in &w.instances {
        area[i as usize] += 1;
    }
    let burning: Vec<u16> = w.meta.burning.iter().map(|&b| b as u16).collect();
    let mut windows = Vec::with_capacity(origins.len());
    let mut pixels = Vec::with_capacity(origins.len());
    for (k, &(x0, y0)) in origins.iter().enumerate() {
        let mut counts = vec![0usize; CLASSES.len()];
        let mut inside = vec![0usize; burning.len()];
        for y in y0..y0 + p.window {
            for x in x0..x0 + p.window {
                counts[w.classes[y * wd + x] as usize] += 1;
                let inst = w.instances[y * wd + x];
                if let Some(b) = burning.iter().position(|&b| b == inst && inst != 0) {
                    inside[b] += 1;
                }
            }
        }
        let n = (p.window * p.window) as f32;
        let burning_share =
            burning.iter().zip(&inside).map(|(&b, &c)| c as f32 / area[b as usize].max(1) as f32).fold(0.0, f32::max);
        let mut truth = WindowTruth {
            origin: [x0, y0],
            fractions: counts.iter().map(|&c| c as f32 / n).collect(),
            fire_px: counts[id::FIRE],
            burning_share,
            concepts: 0,
            captions: Vec::new(),
        };
        truth.concepts = concepts_of(&truth, style);
        let mut rng = ChaCha8Rng::seed_from_u64(map_seed(seed, k));
        truth.captions = captions(truth.concepts, p.captions_per_window, &mut rng);
        windows.push(truth);
        pixels.push(crate::belief::openvocab::resample_window(&rgb, wd, x0, y0, p.window, p.res));
    }
    Ok((Town { index, style, windows, pixels }, grid, seed, fires))
}

/// Writes town `index` (PNG first, then the JSON that marks it complete).
pub fn write_town(dir: &Path, p: &ClipDataParams, index: usize) -> Result<Town> {
    let (town, grid, seed, fires) = make_town(p, index)?;
    let r = p.res;
    let (gw, gh) = (grid[0] * r, grid[1] * r);
    let mut img = vec![0u8; gw * gh * 3];
    for (k, px) in town.pixels.iter().enumerate() {
        let (gx, gy) = (k % grid[0], k / grid[0]);
        for ch in 0..3 {
            for y in 0..r {
                for x in 0..r {
                    img[((gy * r + y) * gw + gx * r + x) * 3 + ch] = px[(ch * r + y) * r + x];
                }
            }
        }
    }
    let name = ClipDataSpec::name(index);
    let png = dir.join(format!("{name}.png"));
    let img = image::RgbImage::from_raw(gw as u32, gh as u32, img).expect("the grid's size");
    crate::io::image::save_png(&image::DynamicImage::ImageRgb8(img), &png)?;
    let file = TownFile { index, seed, style: town.style.number(), fires, grid, windows: town.windows.clone() };
    let json = dir.join(format!("{name}.json"));
    let text = serde_json::to_string(&file).map_err(|e| Error::invalid("town json", e.to_string()))?;
    atomic_write(&json, |w| w.write_all(text.as_bytes()))?;
    Ok(town)
}

/// Reads town `index` of `dir` back, checking it against `p`.
pub fn load_town(dir: &Path, index: usize, p: &ClipDataParams) -> Result<Town> {
    let name = ClipDataSpec::name(index);
    let json = dir.join(format!("{name}.json"));
    let text = std::fs::read_to_string(&json).map_err(|e| Error::io(&json, e))?;
    let file: TownFile = serde_json::from_str(&text).map_err(|e| Error::format(&json, e.to_string()))?;
    let style = Style::from_number(file.style).ok_or_else(|| Error::format(&json, "style is not 1-3"))?;
    let n = file.grid[0] * file.grid[1];
    if file.index != index || file.windows.len() != n || n == 0 {
        return Err(Error::format(
            &json,
            format!("index {} and {} windows for a grid of {n}", file.index, file.windows.len()),
        ));
    }
    let png = dir.join(format!("{name}.png"));
    let img = crate::io::image::read_rgb(&png)?;
    let r = p.res;
    if img.width() as usize != file.grid[0] * r || img.height() as usize != file.grid[1] * r {
        return Err(Error::format(
            &png,
            format!("{} x {} px, not a grid of {:?} tiles of {r}", img.width(), img.height(), file.grid),
        ));
    }
    let gw = file.grid[0] * r;
    let raw = img.as_raw();
    let pixels = (0..n)
        .map(|k| {
            let (gx, gy) = (k % file.grid[0], k / file.grid[0]);
            let mut px = vec![0u8; 3 * r * r];
            for ch in 0..3 {
                for y in 0..r {
                    for x in 0..r {
                        px[(ch * r + y) * r + x] = raw[((gy * r + y) * gw + gx * r + x) * 3 + ch];
                    }
                }
            }
            px
        })
        .collect();
    Ok(Town { index, style, windows: file.windows, pixels })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(towns: usize) -> ClipDataParams {
        ClipDataParams {
            caption_version: CAPTION_VERSION,
            towns,
            seed: 7,
            size_m: 300.0,
            gsd: 1.0,
            window: 224,
            stride: 112,
            res: 16,
            captions_per_window: 6,
        }
    }

    #[test]
    fn captions_name_only_what_their_window_has_and_never_the_held_out_phrasing() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for mask in 1u32..(1 << CONCEPTS.len()).min(1 << 12) {
            for c in captions(mask, 3, &mut rng) {
                assert!(positive(c.concepts, mask), "{:?} names concepts outside {mask:b}", c.text);
                assert!(c.concepts != 0 && c.concepts.count_ones() <= 2);
                assert!(!c.text.contains("house on fire"), "{:?}", c.text);
                let fire = 1 << concept("fire").unwrap();
                if c.concepts & fire != 0 {
                    let phrasings = CONCEPTS[concept("fire").unwrap()].phrasings;
                    assert!(phrasings.iter().any(|p| c.text.contains(p)), "{:?}", c.text);
                }
            }
        }
        assert!(positive(0b0100, 0b0110) && !positive(0b0101, 0b0110));
    }

    #[test]
    fn a_window_without_any_concept_takes_its_dominant_class() {
        let mut fractions = vec![0.0f32; CLASSES.len()];
        fractions[id::WATER] = 0.06;
        fractions[id::GRASS] = 0.2;
        fractions[id::TREE] = 0.1;
        let w =
            WindowTruth { origin: [0, 0], fractions, fire_px: 0, burning_share: 0.0, concepts: 0, captions: vec![] };
        assert_eq!(concepts_of(&w, Style::Dense), 1 << concept("grass").unwrap());
        let mut burning = w.clone();
        burning.fire_px = 30;
        assert_eq!(concepts_of(&burning, Style::Dense), 1 << concept("fire").unwrap());
    }

    #[test]
    fn towns_are_made_by_index_written_and_read_back_and_their_fire_is_captioned() {
        let dir = tempfile::tempdir().unwrap();
        let p = params(3);
        let a = write_town(dir.path(), &p, 2).unwrap();
        let b = load_town(dir.path(), 2, &p).unwrap();
        assert_eq!(a.windows, b.windows);
        assert_eq!(a.pixels, b.pixels);
        assert_eq!(a.windows.len(), 4); // 300 px: origins 0 and 76 on each axis
        assert!(a.pixels.iter().all(|px| px.len() == 3 * 16 * 16));
        // the same town again: the same truth and pixels
        let (again, ..) = make_town(&p, 2).unwrap();
        assert_eq!(again.windows, a.windows);
        assert_eq!(again.pixels, a.pixels);
        // every pixel lies wholly inside some window here, so the fire is in one
        let fire = 1 << concept("fire").unwrap();
        assert!(
            a.windows.iter().any(|w| w.concepts & fire != 0),
            "{:?}",
            a.windows.iter().map(|w| w.fire_px).collect::<Vec<_>>()
        );
        for w in &a.windows {
            assert!((w.fractions.iter().sum::<f32>() - 1.0).abs() < 1e-4);
            assert!(w.captions.iter().all(|c| positive(c.concepts, w.concepts)));
        }
    }

    #[test]
    fn a_directory_refuses_other_parameters_and_a_truncated_town_counts_as_missing() {
        let dir = tempfile::tempdir().unwrap();
        let spec = |p: ClipDataParams| ClipDataSpec { params: p, out: dir.path().to_path_buf(), shard: None };
        let s = spec(params(2));
        s.claim_directory().unwrap();
        s.claim_directory().unwrap(); // the same parameters again
        let mut other = params(2);
        other.res = 32;
        let err = spec(other).claim_directory().unwrap_err().to_string();
        assert!(err.contains("res = 16, not 32"), "{err}");
        write_town(dir.path(), &s.params, 0).unwrap();
        assert!(s.done(0) && !s.done(1));
        let png = dir.path().join("town_000000.png");
        let bytes = std::fs::read(&png).unwrap();
        std::fs::write(&png, &bytes[..bytes.len() / 2]).unwrap();
        assert!(!s.done(0));
    }

    #[test]
    fn shards_split_the_towns() {
        let mk = |shard| ClipDataSpec { params: params(10), out: PathBuf::from("x"), shard };
        let all: Vec<usize> = (0..3).flat_map(|i| mk(Some(Shard { index: i, count: 3 })).indices()).collect();
        let mut sorted = all.clone();
        sorted.sort();
        assert_eq!(sorted, mk(None).indices());
        assert_eq!(town_recipe(7, 4), town_recipe(7, 4));
        assert_ne!(town_recipe(7, 4).0, town_recipe(7, 5).0);
    }
}
