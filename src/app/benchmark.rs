//! The benchmark suite: every planner on every map of a dataset, scored on the GPU (one
//! plan at a time on the device; planning runs on all cores) or on the CPU twin.

use std::sync::Mutex;

use crate::error::{Error, Result};
use crate::eval::benchmark::{run, BenchmarkSpec, Row};
use crate::gpu::Engine;
use crate::map::BeliefMap;
use crate::reference::visibility::VisSums;
use crate::trajectory::TrajectorySet;

pub struct BenchmarkRun {
    pub rows: Vec<Row>,
    /// What scored the plans: the adapter, or the CPU twin.
    pub scorer: String,
    pub wall_s: f64,
}

/// Runs `spec`, scoring on `engine` (None: the CPU twin).
pub fn benchmark(engine: Option<&Engine>, spec: &BenchmarkSpec) -> Result<BenchmarkRun> {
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
    Ok(BenchmarkRun { rows, scorer, wall_s: t0.elapsed().as_secs_f64() })
}
