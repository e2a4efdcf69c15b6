//! A synthetic belief dataset written shard by shard, resuming where a killed run stopped.

use crate::dataset::{write_with, DatasetSpec, Expert};
use crate::error::{Error, Result};

/// Makes the maps of `spec` still missing (with `expert` trajectories when given).
/// What a dataset run wrote (`dataset --json`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct DatasetReport {
    pub out: String,
    pub manifest: String,
    pub maps: usize,
    /// Maps made by this run (the rest were there and kept).
    pub made: usize,
    pub seconds: f64,
}

pub fn dataset(spec: &DatasetSpec, expert: Option<&Expert>) -> Result<DatasetReport> {
    spec.validate()?;
    if expert.is_some_and(|e| e.poses < 2) {
        return Err(Error::invalid("expert_poses", "need at least 2"));
    }
    let todo = spec.pending(expert.is_some());
    let total = spec.indices().len();
    if todo < total {
        tracing::info!(done = total - todo, todo, "resuming: finished maps are kept");
    }
    let bar = crate::progress::bar(total as u64, "maps");
    let t0 = std::time::Instant::now();
    let entries = write_with(spec, expert, &|| bar.inc(1))?;
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    tracing::info!(
        maps = entries.len(),
        made = todo,
        seconds = secs,
        maps_per_minute = if secs > 0.0 { todo as f64 / secs * 60.0 } else { 0.0 },
        manifest = %spec.manifest_path().display(),
        "dataset written"
    );
    Ok(DatasetReport {
        out: spec.out.display().to_string(),
        manifest: spec.manifest_path().display().to_string(),
        maps: entries.len(),
        made: todo,
        seconds: secs,
    })
}
