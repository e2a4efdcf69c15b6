//! The benchmark suite: every planner on every map of a dataset, scored on the GPU (one
//! plan at a time on the device; planning runs on all cores) or on the CPU twin.

use std::path::Path;
use std::sync::Mutex;

use super::plan::PlannerName;
use crate::error::{Error, Result};
use crate::eval::benchmark::{report, run, write_outputs, BenchmarkSpec};
use crate::gpu::Engine;
use crate::map::BeliefMap;
use crate::named::Named;
use crate::reference::visibility::VisSums;
use crate::trajectory::TrajectorySet;

/// What the report says the run was.
pub struct About<'a> {
    pub datasets: &'a [std::path::PathBuf],
    /// This run's share of the maps (the report and CSV say so).
    pub shard: Option<crate::dataset::Shard>,
    pub planners: &'a [PlannerName],
    /// Per round, px.
    pub budget: f64,
    pub spacing: f64,
    pub figures: crate::eval::plot::Figures,
}

/// Runs `spec`, scoring on `engine` (None: the CPU twin), writes per_map.csv, report.md and
/// the plots to `out`, and returns the report.
pub fn benchmark(engine: Option<&Engine>, spec: &BenchmarkSpec, about: &About, out: &Path) -> Result<String> {
    if spec.ks.is_empty() || spec.ks.contains(&0) {
        return Err(Error::invalid("k", "team sizes must be at least 1"));
    }
    if spec.maps.is_empty() {
        return Err(Error::invalid("limit", "no maps to run"));
    }
    let one = Mutex::new(());
    let score = |b: &BeliefMap, t: &TrajectorySet| -> Result<VisSums> {
        let _one = match engine {
            Some(_) => Some(one.lock().map_err(|_| Error::Gpu("GPU lock poisoned".into()))?),
            None => None,
        };
        super::score::score(engine, b, t, spec.sensor, false).map(|s| s.sums)
    };
    let bar = crate::progress::bar(spec.maps.len() as u64, "maps");
    let t0 = std::time::Instant::now();
    let rows = run(spec, &score, &|| bar.inc(1))?;
    bar.finish_and_clear();
    let scorer = engine.map_or_else(|| super::score::CPU_TWIN.to_string(), |e| e.adapter_label());
    let names: Vec<&str> = about.planners.iter().map(|p| p.name()).collect();
    let line = format!(
        "{} maps from {}{}, planners {names:?}, K {:?}, budget {} px per round, spacing {} px, seed {}, sensor r_max {} \
         fov {} deg; scored on {scorer}; {} CPU threads; wall time {:.1} s.",
        spec.maps.len(),
        about.datasets.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", "),
        about.shard.map_or(String::new(), |s| format!(" (shard {}/{})", s.index, s.count)),
        spec.ks,
        about.budget,
        about.spacing,
        spec.seed,
        spec.sensor.r_max,
        spec.sensor.fov_deg,
        rayon::current_num_threads(),
        t0.elapsed().as_secs_f64()
    );
    let csv = match about.shard {
        Some(s) => format!("per_map-{}-of-{}.csv", s.index, s.count),
        None => "per_map.csv".into(),
    };
    crate::io::staged(out, |out| write_outputs(&rows, &line, out, &csv, &about.figures))?;
    Ok(report(&rows, &line))
}

/// Merges the per-map CSVs of benchmark runs (the shards of one run, or runs on different
/// datasets) into one per_map.csv, report.md and plots in `out`; returns the report.
pub fn merge(from: &[std::path::PathBuf], out: &Path, figures: &crate::eval::plot::Figures) -> Result<String> {
    let mut rows = crate::eval::benchmark::read_rows(from)?;
    if rows.is_empty() {
        return Err(Error::invalid("from", "the folders hold no benchmark rows"));
    }
    let before = rows.len();
    rows.sort_by(|a, b| (&a.kind, &a.map, &a.planner, a.k).cmp(&(&b.kind, &b.map, &b.planner, b.k)));
    rows.dedup_by(|a, b| (&a.kind, &a.map, &a.planner, a.k) == (&b.kind, &b.map, &b.planner, b.k));
    if rows.len() != before {
        tracing::warn!(
            duplicates = before - rows.len(),
            "the same (map, planner, K) appears in several inputs; kept one"
        );
    }
    let line = format!(
        "Merged from {}: {} rows.",
        from.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", "),
        rows.len()
    );
    crate::io::staged(out, |out| write_outputs(&rows, &line, out, "per_map.csv", figures))?;
    Ok(report(&rows, &line))
}
