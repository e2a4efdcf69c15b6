//! Synthetic belief datasets as in the paper's experiments: irregular smooth blobs, sparse
//! scattered anisotropic Gaussians, and both in one map. Every map has its own seed derived
//! from the run seed and its index, so shards of one run produce exactly the maps (and the
//! bytes) of the unsharded run.

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use serde_json::json;

use crate::error::{Error, Result};
use crate::io::atomic_write;
use crate::map::{normalise, BeliefMap};
use crate::named::Named;
use crate::seeds::map_seed;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    Blobs,
    Gaussians,
    Mixed,
}

impl Named for Kind {
    const NAMES: &'static [(&'static str, Self)] =
        &[("blobs", Kind::Blobs), ("gaussians", Kind::Gaussians), ("mixed", Kind::Mixed)];
}

/// `I/N`: this process makes the maps whose index is I modulo N.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (i, n) = s.split_once('/').ok_or_else(|| format!("{s:?} is not I/N"))?;
        let (index, count): (usize, usize) = (
            i.trim().parse().map_err(|_| format!("{i:?} is not a number"))?,
            n.trim().parse().map_err(|_| format!("{n:?} is not a number"))?,
        );
        if count == 0 || index >= count {
            return Err(format!("shard {index}/{count}: need 0 <= I < N"));
        }
        Ok(Shard { index, count })
    }
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Value noise in [0, 1]: random values on a grid of `cell` px, smoothly interpolated.
fn value_noise(rng: &mut ChaCha8Rng, size: usize, cell: f64) -> Vec<f64> {
    let g = (size as f64 / cell).ceil() as usize + 2;
    let grid: Vec<f64> = (0..g * g).map(|_| rng.random::<f64>()).collect();
    let mut out = vec![0.0; size * size];
    for i in 0..size {
        let fy = i as f64 / cell;
        let (y0, ty) = (fy.floor() as usize, smoothstep(0.0, 1.0, fy.fract()));
        for j in 0..size {
            let fx = j as f64 / cell;
            let (x0, tx) = (fx.floor() as usize, smoothstep(0.0, 1.0, fx.fract()));
            let v = |y: usize, x: usize| grid[y * g + x];
            let top = v(y0, x0) * (1.0 - tx) + v(y0, x0 + 1) * tx;
            let bottom = v(y0 + 1, x0) * (1.0 - tx) + v(y0 + 1, x0 + 1) * tx;
            out[i * size + j] = top * (1.0 - ty) + bottom * ty;
        }
    }
    out
}

/// Irregular smooth blobs: two octaves of value noise, thresholded with a soft edge, times a
/// slowly varying intensity.
fn blobs(rng: &mut ChaCha8Rng, size: usize, sparse: bool) -> (Vec<f64>, serde_json::Value) {
    let cell = rng.random_range(0.08..0.22) * size as f64;
    let mut field = value_noise(rng, size, cell);
    let detail = value_noise(rng, size, cell * 0.45);
    for (f, d) in field.iter_mut().zip(&detail) {
        *f = 0.72 * *f + 0.28 * d;
    }
    normalise(&mut field);
    let threshold = if sparse { rng.random_range(0.74..0.84) } else { rng.random_range(0.64..0.78) };
    let edge = rng.random_range(0.04..0.12);
    let mut intensity = value_noise(rng, size, cell * 2.5);
    normalise(&mut intensity);
    let (i_lo, i_hi) = (rng.random_range(0.25..0.6), rng.random_range(0.8..1.0));
    let out = field
        .iter()
        .zip(&intensity)
        .map(|(&f, &s)| smoothstep(threshold, threshold + edge, f) * (i_lo + (i_hi - i_lo) * s))
        .collect();
    (out, json!({ "cell_px": cell, "threshold": threshold, "edge": edge, "intensity": [i_lo, i_hi] }))
}

/// A random number of sparse anisotropic Gaussians, max-combined.
fn scattered(rng: &mut ChaCha8Rng, size: usize, few: bool) -> (Vec<f64>, serde_json::Value) {
    let n = if few { rng.random_range(2..=6) } else { rng.random_range(3..=12) };
    let g = crate::belief::synthetic::random_gaussians(rng, size, size, n, 0.05..0.95, 0.012..0.06, 0.3..1.0);
    (crate::belief::synthetic::gaussian_field(size, size, &g), json!({ "count": n, "gaussians": g }))
}

/// One map of `kind` with its generation parameters.
pub fn generate(kind: Kind, size: usize, seed: u64) -> (BeliefMap, serde_json::Value) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (values, params) = match kind {
        Kind::Blobs => blobs(&mut rng, size, false),
        Kind::Gaussians => scattered(&mut rng, size, false),
        Kind::Mixed => {
            let (a, pa) = blobs(&mut rng, size, true);
            let (b, pb) = scattered(&mut rng, size, true);
            (a.iter().zip(&b).map(|(x, y)| x.max(*y)).collect(), json!({ "blobs": pa, "gaussians": pb }))
        }
    };
    let data = values.into_iter().map(|v| v.clamp(0.0, 1.0) as f32).collect();
    (BeliefMap { height: size, width: size, data }, params)
}

/// One manifest line.
#[derive(Debug, Clone, Serialize)]
pub struct Entry {
    pub file: String,
    pub preview: String,
    pub kind: Kind,
    pub index: usize,
    pub seed: u64,
    pub size: usize,
    pub params: serde_json::Value,
    /// The expert trajectory (CSV) and its length, when the run makes expert data.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expert: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expert_length: Option<f64>,
}

/// Expert trajectories for training: each map's plan from a seeded start in the upper-left
/// quarter, resampled by arc length to `poses` poses with heading.
pub struct Expert {
    pub planner: Box<dyn crate::planner::Planner>,
    pub poses: usize,
    pub budget: f64,
    pub sensor: crate::sensor::Sensor,
    /// The whole path's cap and refinement (refined on the CPU twin: maps run in parallel).
    pub team: crate::planner::TeamOpts,
    /// The planner's own settings as the caller describes them (recorded, so that a resume
    /// with other planner flags is refused).
    pub settings: String,
}

impl Expert {
    /// What the dataset record (`dataset-KIND.json`) keeps of this expert.
    fn record(&self) -> serde_json::Value {
        json!({
            "planner": self.planner.name(),
            "poses": self.poses,
            "budget": self.budget,
            "total_budget": if self.team.total_budget.is_finite() { json!(self.team.total_budget) } else { json!(null) },
            "refine": format!("{:?}", self.team.refine),
            "sensor": self.sensor,
            "settings": self.settings,
        })
    }
}

/// The file beside the manifests recording what a dataset directory's maps of `kind` were
/// made with (`dataset-blobs.json`): kinds have their own map names, so one directory may
/// hold several, each with its own record.
pub fn record_name(kind: Kind) -> String {
    format!("dataset-{}.json", kind.name())
}

/// The flag each recorded parameter comes from, for the message that refuses a resume.
const RECORD_FLAGS: &[(&str, &str)] = &[
    ("kind", "--kind"),
    ("count", "--count"),
    ("size", "--size"),
    ("seed", "--seed"),
    ("expert", "--expert"),
    ("planner", "--expert"),
    ("poses", "--expert-poses"),
    ("budget", "--budget"),
    ("total_budget", "--total-budget"),
    ("refine", "the --refine flags"),
    ("sensor", "the sensor flags (--r-max, --fov-deg, --k-r, --k-theta)"),
    ("settings", "the planner's flags"),
];

fn record_of(spec: &DatasetSpec, expert: Option<&Expert>) -> serde_json::Value {
    json!({
        "version": 1,
        "kind": spec.kind,
        "count": spec.count,
        "size": spec.size,
        "seed": spec.seed,
        "expert": expert.map(|e| e.record()),
    })
}

/// The first recorded parameter where `had` and `want` differ, as "(flag, had, want)".
fn first_difference(had: &serde_json::Value, want: &serde_json::Value) -> Option<(String, String, String)> {
    for (key, flag) in RECORD_FLAGS {
        let (a, b) = (had.get(*key), want.get(*key));
        let (a, b) = match (a, b) {
            (Some(a), Some(b)) if a.is_object() && b.is_object() && *key == "expert" => {
                if let Some(d) = first_difference(a, b) {
                    return Some(d);
                }
                continue;
            }
            (a, b) => (a.cloned().unwrap_or_default(), b.cloned().unwrap_or_default()),
        };
        if a != b {
            let show = |v: &serde_json::Value| if v.is_null() { "none".to_string() } else { v.to_string() };
            return Some((flag.to_string(), show(&a), show(&b)));
        }
    }
    (had != want).then(|| ("the dataset's parameters".into(), had.to_string(), want.to_string()))
}

/// Records `spec` and `expert` in `dataset-KIND.json`, or, when the directory has one, checks
/// that this run's parameters are the recorded ones (a resume into a directory made with
/// other ones is refused, naming the first differing flag).
fn claim(spec: &DatasetSpec, expert: Option<&Expert>) -> Result<()> {
    let name = record_name(spec.kind);
    let path = spec.out.join(&name);
    let want = record_of(spec, expert);
    let check = |text: &str| -> Result<()> {
        let had: serde_json::Value =
            serde_json::from_str(text).map_err(|e| Error::format(&path, format!("not a dataset record: {e}")))?;
        if let Some((flag, a, b)) = first_difference(&had, &want) {
            return Err(Error::invalid(
                "out",
                format!(
                    "{} was made with {flag} = {a}, not {b}: resume with the same parameters or use another --out",
                    spec.out.display()
                ),
            ));
        }
        Ok(())
    };
    match std::fs::read_to_string(&path) {
        Ok(text) => check(&text),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let maps = spec.out.join("maps");
            let prefix = format!("{}_", spec.kind.name());
            let has_maps = std::fs::read_dir(&maps)
                .map(|d| d.flatten().any(|e| e.file_name().to_string_lossy().starts_with(&prefix)))
                .unwrap_or(false);
            if has_maps {
                return Err(Error::invalid(
                    "out",
                    format!(
                        "{} holds {} maps but no {name} (made by hand or by an older version): \
                         their parameters are unknown, so they are not resumed; use another --out",
                        spec.out.display(),
                        spec.kind.name()
                    ),
                ));
            }
            let text = serde_json::to_string_pretty(&want).map_err(|e| Error::invalid("dataset", e.to_string()))?;
            atomic_write(&path, |w| w.write_all(text.as_bytes()))?;
            // a shard started at the same moment with other parameters: one record wins
            let now = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
            check(&now)
        }
        Err(e) => Err(Error::io(&path, e)),
    }
}

#[derive(Debug, Clone)]
pub struct DatasetSpec {
    pub kind: Kind,
    pub count: usize,
    pub size: usize,
    pub seed: u64,
    pub out: PathBuf,
    pub shard: Option<Shard>,
}

impl DatasetSpec {
    /// The maps of this run that still need making (a killed run resumes with the rest).
    pub fn pending(&self, expert: bool) -> usize {
        self.indices().into_iter().filter(|&i| !self.done(i, expert)).count()
    }

    fn done(&self, i: usize, expert: bool) -> bool {
        let name = self.map_name(i);
        let have = |p: String| self.out.join(p).is_file();
        have(format!("maps/{name}.npy"))
            && have(format!("previews/{name}.png"))
            && (!expert || have(format!("experts/{name}.csv")))
    }

    /// Whether map `i`'s files are whole and right: the map equal to `map` (regenerated from
    /// its seed), the preview a PNG of the preview's size, the expert a trajectory of
    /// `poses` poses. Anything else (a truncated or foreign file) is made again.
    fn intact(&self, i: usize, map: &BeliefMap, poses: Option<usize>) -> bool {
        let name = self.map_name(i);
        let at = |p: String| self.out.join(p);
        let same_map = BeliefMap::load(&at(format!("maps/{name}.npy")))
            .is_ok_and(|b| b.height == map.height && b.width == map.width && b.data == map.data);
        let side = 128u32.min(map.width as u32);
        let preview_ok = image::image_dimensions(at(format!("previews/{name}.png"))).is_ok_and(|d| d == (side, side))
            && crate::io::image::decode(&at(format!("previews/{name}.png"))).is_ok();
        let expert_ok = poses.is_none_or(|n| {
            crate::trajectory::TrajectorySet::read_csv(&at(format!("experts/{name}.csv")))
                .is_ok_and(|t| t.trajectories.len() == 1 && t.trajectories[0].poses.len() == n)
        });
        same_map && preview_ok && expert_ok
    }

    pub fn validate(&self) -> Result<()> {
        if self.count == 0 {
            return Err(Error::invalid("count", "must be at least 1"));
        }
        if !(16..=8192).contains(&self.size) {
            return Err(Error::invalid("size", format!("{} is not in 16..=8192", self.size)));
        }
        Ok(())
    }

    /// The indices this process makes.
    pub fn indices(&self) -> Vec<usize> {
        let s = self.shard.unwrap_or(Shard { index: 0, count: 1 });
        (s.index..self.count).step_by(s.count).collect()
    }

    /// Manifest path: `manifest-KIND.jsonl`, or `manifest-KIND-I-of-N.jsonl` for a shard, so
    /// that kinds share a folder as their maps and records do.
    pub fn manifest_path(&self) -> PathBuf {
        let kind = self.kind.name();
        match self.shard {
            None => self.out.join(format!("manifest-{kind}.jsonl")),
            Some(s) => self.out.join(format!("manifest-{kind}-{}-of-{}.jsonl", s.index, s.count)),
        }
    }

    pub fn map_name(&self, index: usize) -> String {
        format!("{}_{index:06}", self.kind.name())
    }
}

fn preview(b: &BeliefMap, path: &Path) -> Result<()> {
    let px: Vec<u8> = b.data.iter().map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
    let img = image::GrayImage::from_raw(b.width as u32, b.height as u32, px)
        .ok_or_else(|| Error::invalid("preview", "bad size"))?;
    let side = 128u32.min(b.width as u32);
    let small = image::imageops::resize(&img, side, side, image::imageops::FilterType::Triangle);
    crate::io::image::save_png(&image::DynamicImage::ImageLuma8(small), path)
}

/// Makes the maps of `spec` (in parallel) and writes them with their previews and the
/// manifest; returns the manifest entries in index order. `progress` is told of each map.
pub fn write(spec: &DatasetSpec, progress: &(dyn Fn() + Sync)) -> Result<Vec<Entry>> {
    write_with(spec, None, progress)
}

/// As [`write`], and with `expert`, also each map's expert trajectory. Maps whose files all
/// exist already are not made again (their files are complete: every write is atomic), so a
/// killed run continues where it stopped; the manifest is written at the end.
pub fn write_with(spec: &DatasetSpec, expert: Option<&Expert>, progress: &(dyn Fn() + Sync)) -> Result<Vec<Entry>> {
    spec.validate()?;
    let mut dirs = vec![spec.out.join("maps"), spec.out.join("previews")];
    if expert.is_some() {
        dirs.push(spec.out.join("experts"));
    }
    std::fs::create_dir_all(&spec.out).map_err(|e| Error::io(&spec.out, e))?;
    claim(spec, expert)?;
    for d in dirs {
        std::fs::create_dir_all(&d).map_err(|e| Error::io(&d, e))?;
    }
    let entries: Vec<Entry> = spec
        .indices()
        .into_par_iter()
        .map(|i| -> Result<Entry> {
            let seed = map_seed(spec.seed, i);
            let (b, params) = generate(spec.kind, spec.size, seed);
            let name = spec.map_name(i);
            let file = format!("maps/{name}.npy");
            let prev = format!("previews/{name}.png");
            let skip = spec.done(i, expert.is_some()) && spec.intact(i, &b, expert.map(|x| x.poses));
            if !skip {
                b.save_npy(&spec.out.join(&file))?;
                preview(&b, &spec.out.join(&prev))?;
            }
            let (mut exp_file, mut exp_len) = (None, None);
            if let Some(x) = expert {
                let path = format!("experts/{name}.csv");
                let full = spec.out.join(&path);
                let traj = if skip {
                    crate::trajectory::TrajectorySet::read_csv(&full)?
                } else {
                    let start = crate::planner::random_starts(b.height, b.width, 1, seed);
                    let planned = crate::planner::plan_team_with(
                        x.planner.as_ref(),
                        &b,
                        &start,
                        x.budget,
                        1.0,
                        x.sensor,
                        seed,
                        &x.team,
                    )?;
                    let mut t = planned;
                    for tr in &mut t.trajectories {
                        tr.poses = crate::planner::resample_count(&tr.poses, x.poses);
                    }
                    t.write_csv(&full)?;
                    t
                };
                exp_len = Some(traj.trajectories.iter().map(|t| t.path_length()).sum());
                exp_file = Some(path);
            }
            progress();
            Ok(Entry {
                file,
                preview: prev,
                kind: spec.kind,
                index: i,
                seed,
                size: spec.size,
                params,
                expert: exp_file,
                expert_length: exp_len,
            })
        })
        .collect::<Result<_>>()?;
    let mut text = String::new();
    for e in &entries {
        text.push_str(&serde_json::to_string(e).map_err(|e| Error::invalid("manifest", e.to_string()))?);
        text.push('\n');
    }
    atomic_write(&spec.manifest_path(), |w| w.write_all(text.as_bytes()))?;
    Ok(entries)
}
