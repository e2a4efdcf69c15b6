//! The demo: a synthetic belief map and a lawnmower team, scored and rendered.

use std::path::Path;

use crate::error::{Error, Result};
use crate::eval::Metrics;
use crate::gpu::Engine;
use crate::io::atomic_write;
use crate::sensor::Sensor;

/// Writes belief.npy, belief.png, trajectories.csv, render.png and metrics.json to `out`
/// for a `size` x `size` map of seed `seed` and a team of `k`; scores on `engine`'s GPU or
/// (None) the CPU twin.
pub fn demo(engine: Option<&Engine>, size: usize, k: usize, seed: u64, sensor: Sensor, out: &Path) -> Result<Metrics> {
    if !(16..=8192).contains(&size) {
        return Err(Error::invalid("size", format!("{size} is not in 16..=8192")));
    }
    if k == 0 || k > size / 4 {
        return Err(Error::invalid("k", format!("{k} agents do not fit a {size} px map")));
    }
    crate::io::staged(out, |out| demo_into(engine, size, k, seed, sensor, out))
}

fn demo_into(engine: Option<&Engine>, size: usize, k: usize, seed: u64, sensor: Sensor, out: &Path) -> Result<Metrics> {
    let belief = crate::belief::synthetic::gaussians(size, size, 6, seed);
    // Lanes as far apart as the sector's width at full range: 2 r_max sin(fov / 2).
    let spacing = (2.0 * sensor.r_max * sensor.half_fov().sin()).max(2.0);
    let trajs = crate::planner::lawnmower(size, size, k, spacing, 4.0);
    belief.save(&out.join("belief.npy"))?;
    belief.save(&out.join("belief.png"))?;
    trajs.write_csv(&out.join("trajectories.csv"))?;
    let sums = super::score::render(
        engine,
        &belief,
        None,
        0.5,
        &trajs,
        None,
        sensor,
        super::score::Look::default(),
        &out.join("render.png"),
    )?;
    let m = Metrics::from_sums(&sums, &trajs, &sensor, belief.height, belief.width);
    let json = serde_json::to_string_pretty(&m).map_err(|e| Error::invalid("json", e.to_string()))?;
    atomic_write(&out.join("metrics.json"), |w| w.write_all(json.as_bytes()))?;
    Ok(m)
}
