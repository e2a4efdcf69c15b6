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
    pub dataset: &'a Path,
    pub planners: &'a [PlannerName],
    /// Per round, px.
    pub budget: f64,
    pub spacing: f64,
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
        "{} maps from {}, planners {names:?}, K {:?}, budget {} px per round, spacing {} px, seed {}, sensor r_max {} \
         fov {} deg; scored on {scorer}; {} CPU threads; wall time {:.1} s.",
        spec.maps.len(),
        about.dataset.display(),
        spec.ks,
        about.budget,
        about.spacing,
        spec.seed,
        spec.sensor.r_max,
        spec.sensor.fov_deg,
        rayon::current_num_threads(),
        t0.elapsed().as_secs_f64()
    );
    write_outputs(&rows, &line, out)?;
    Ok(report(&rows, &line))
}
