//! Upper bounds on every size a user controls, checked before anything is allocated: a
//! size past one of these exits 2 naming the flag and the limit instead of aborting on a
//! failed allocation. Counts that the adapter bounds (drones, GEMM shapes) are checked
//! against its binding size where the adapter is known ([`gpu_bytes`]); the rest against the
//! constants below and the machine's memory ([`host_bytes`]).

use crate::error::{Error, Result};

/// Largest side of a belief grid, cells (a 8192 x 8192 f32 map is 256 MiB).
pub const MAX_GRID_SIDE: usize = 8192;
/// Largest number of poses in one trajectory.
pub const MAX_POSES: usize = 1 << 20;
/// Largest diffusion horizon (poses a trajectory of the UNet).
pub const MAX_HORIZON: usize = 16384;
/// Largest count of drones one simulation flies (16.7 million; the adapter's binding size
/// bounds it further: 96 bytes a drone).
pub const MAX_DRONES: usize = 1 << 24;
/// Largest team (drones planned together).
pub const MAX_TEAM: usize = 1024;
/// Most candidate teams one diffusion plan samples (`--candidates`; sampled one after
/// another, so time, not memory, bounds it).
pub const MAX_CANDIDATES: usize = 1024;
/// Most GPU samplers (devices) one diffusion planner opens (`benchmark --samplers`; each
/// holds a copy of the network).
pub const MAX_SAMPLERS: usize = 64;
/// Largest batch of a GPU pass (windows, maps, trajectories).
pub const MAX_BATCH: usize = 65536;
/// Largest count of maps, towns or runs one command makes.
pub const MAX_COUNT: usize = 10_000_000;
/// Largest Gaussian smoothing, cells (a wider blur flattens any map this side allows).
pub const MAX_SIGMA: f64 = MAX_GRID_SIDE as f64;
/// Integration steps one simulated drone may take (a day at a 2 ms step is 4.3e7).
pub const MAX_SIM_STEPS: f64 = 5e7;

/// Bytes of memory this machine has for one allocation: MemAvailable from /proc/meminfo
/// (Linux), else 16 GiB.
pub fn machine_bytes() -> u64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("MemAvailable:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse::<u64>().ok()))
        })
        .map(|kb| kb * 1024)
        .unwrap_or(16 << 30)
}

fn human(b: f64) -> String {
    if b >= (1u64 << 30) as f64 {
        format!("{:.1} GiB", b / (1u64 << 30) as f64)
    } else {
        format!("{:.1} MiB", b / (1u64 << 20) as f64)
    }
}

/// `bytes` (computed in f64, so that an overflowing product is still caught) fit in the
/// machine's memory, else an error naming `flag`.
pub fn host_bytes(flag: &str, bytes: f64, what: &str) -> Result<()> {
    let have = machine_bytes() as f64;
    if !(bytes <= have) {
        return Err(Error::invalid(
            flag,
            format!("{what} would need {}, more than the {} this machine has free", human(bytes), human(have)),
        ));
    }
    Ok(())
}

/// `bytes` fit in one binding of the adapter (`max_binding`), else an error naming `flag`.
pub fn gpu_bytes(flag: &str, bytes: f64, max_binding: u64, what: &str) -> Result<()> {
    if !(bytes <= max_binding as f64) {
        return Err(Error::invalid(
            flag,
            format!(
                "{what} would need a {} GPU buffer, past the adapter's {} a binding",
                human(bytes),
                human(max_binding as f64)
            ),
        ));
    }
    Ok(())
}

/// A count in `lo..=hi`, else an error naming `flag` and the range.
pub fn count(flag: &str, n: usize, lo: usize, hi: usize) -> Result<()> {
    if n < lo || n > hi {
        return Err(Error::invalid(flag, format!("{n} is not in {lo}..={hi}")));
    }
    Ok(())
}

/// Poses a path of `length` px sampled every `spacing` px has, checked against
/// [`MAX_POSES`] (`flag` names the spacing).
pub fn poses_at_spacing(flag: &str, length: f64, spacing: f64) -> Result<()> {
    let n = length / spacing;
    if !(n <= MAX_POSES as f64) {
        return Err(Error::invalid(
            flag,
            format!(
                "{spacing} px along a {length:.0} px path is {n:.3e} poses, past the {MAX_POSES} a trajectory may hold"
            ),
        ));
    }
    Ok(())
}

/// clap parsers that carry the bounds into `--help`-level errors (exit 2, the flag named).
pub mod parse {
    use super::*;

    fn ranged(s: &str, lo: usize, hi: usize) -> std::result::Result<usize, String> {
        let n: usize = s.trim().parse().map_err(|_| format!("{s:?} is not a whole number"))?;
        if n < lo || n > hi {
            return Err(format!("{n} is not in {lo}..={hi}"));
        }
        Ok(n)
    }

    /// A belief grid side, 1..=[`MAX_GRID_SIDE`].
    pub fn grid_side(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 1, MAX_GRID_SIDE)
    }

    /// A belief grid side or 0 (none), 0..=[`MAX_GRID_SIDE`].
    pub fn grid_side_or_none(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 0, MAX_GRID_SIDE)
    }

    /// Drones of one team, 1..=[`MAX_TEAM`].
    pub fn team(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 1, MAX_TEAM)
    }

    /// A batch of windows, maps or trajectories, 1..=[`MAX_BATCH`].
    pub fn batch(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 1, MAX_BATCH)
    }

    /// Candidate teams of one diffusion plan, 1..=[`MAX_CANDIDATES`].
    pub fn candidates(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 1, MAX_CANDIDATES)
    }

    /// GPU samplers of a diffusion planner, 1..=[`MAX_SAMPLERS`].
    pub fn samplers(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 1, MAX_SAMPLERS)
    }

    /// An image side or 0 (none), 0..=16384 pixels.
    pub fn image_side_or_none(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 0, 16384)
    }

    /// A count of simulated drones, 1..=[`MAX_DRONES`] (the adapter may bound it lower).
    pub fn drones(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 1, MAX_DRONES)
    }

    /// Poses of one trajectory, 2..=[`MAX_POSES`].
    pub fn poses(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 2, MAX_POSES)
    }

    /// A diffusion horizon, 1..=[`MAX_HORIZON`].
    pub fn horizon(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 1, MAX_HORIZON)
    }

    /// A count of maps, towns or runs, 1..=[`MAX_COUNT`].
    pub fn count(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 1, MAX_COUNT)
    }

    /// A count that may be 0, 0..=[`MAX_COUNT`].
    pub fn count_or_none(s: &str) -> std::result::Result<usize, String> {
        ranged(s, 0, MAX_COUNT)
    }

    fn ranged_f64(s: &str, lo: f64, hi: f64, unit: &str) -> std::result::Result<f64, String> {
        let v: f64 = s.trim().parse().map_err(|_| format!("{s:?} is not a number"))?;
        if !(lo..=hi).contains(&v) {
            return Err(format!("{v} is not in {lo}..={hi}{unit}"));
        }
        Ok(v)
    }

    /// A Gaussian smoothing in cells, 0..=[`MAX_SIGMA`].
    pub fn sigma(s: &str) -> std::result::Result<f64, String> {
        ranged_f64(s, 0.0, MAX_SIGMA, " cells")
    }

    /// The belief's dense-map weight, 0..=100.
    pub fn dense_weight(s: &str) -> std::result::Result<f64, String> {
        ranged_f64(s, 0.0, 100.0, "")
    }
}
