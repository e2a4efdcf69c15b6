//! Flight logs: the flown states of `simulate`, one CSV row per drone and logged frame:
//! `traj,time,x,y,z,vx,vy,vz,roll,pitch,yaw,f1,f2,f3,f4` (ENU metres, radians, newtons).

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Error, Result};

pub const HEADER: &str = "traj,time,x,y,z,vx,vy,vz,roll,pitch,yaw,f1,f2,f3,f4";

/// One logged state of one drone.
pub struct Row {
    pub traj: u32,
    pub time: f64,
    pub p: [f64; 3],
    pub v: [f64; 3],
    pub euler: [f64; 3],
    /// Motor thrust commands.
    pub cmd: [f64; 4],
}

fn fields(r: &Row) -> Vec<String> {
    let mut f = vec![r.traj.to_string(), format!("{:.3}", r.time)];
    f.extend(r.p.iter().chain(&r.v).map(|x| format!("{x:.4}")));
    f.extend(r.euler.iter().map(|x| format!("{x:.5}")));
    f.extend(r.cmd.iter().map(|x| format!("{x:.4}")));
    f
}

/// Writes `rows` (in the order given) atomically.
pub fn write(path: &Path, rows: impl IntoIterator<Item = Row>) -> Result<()> {
    write_with(path, |w| rows.into_iter().try_for_each(w))
}

/// Writes a log atomically from `fill`, which hands each row to the writer it is given as it
/// comes (a flight streamed from the GPU); an error from `fill` leaves no file.
pub fn write_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn FnMut(Row) -> std::io::Result<()>) -> std::io::Result<()>,
) -> Result<()> {
    super::atomic::atomic_write(path, |out| {
        let mut wr = csv::Writer::from_writer(out);
        wr.write_record(HEADER.split(','))?;
        fill(&mut |r: Row| wr.write_record(fields(&r)).map_err(std::io::Error::from))?;
        wr.flush()
    })
}

/// The flown positions back in grid px (`metres_per_px`, `origin` = the world position of cell
/// (0, 0)), one path per trajectory id, in id order.
pub fn read_flown(path: &Path, metres_per_px: f64, origin: [f64; 2]) -> Result<Vec<Vec<(f64, f64)>>> {
    let scale = crate::units::GridScale::new(metres_per_px, origin)?;
    Ok(read_flown_poses(path, &scale)?
        .trajectories
        .into_iter()
        .map(|t| t.poses.iter().map(|p| (p.x, p.y)).collect())
        .collect())
}

/// The flown states as grid poses (position and yaw; ENU yaw is counter-clockwise from east,
/// the grid's theta clockwise from +x, since y points down), one trajectory per id, so that
/// what was flown is scored as a plan is (`eval --flown`).
pub fn read_flown_poses(path: &Path, scale: &crate::units::GridScale) -> Result<crate::trajectory::TrajectorySet> {
    use crate::trajectory::{Pose, Trajectory, TrajectorySet};
    let not_log = || Error::format(path, "not a flown-states CSV from `simulate` (header traj,time,x,y,z,...,yaw,...)");
    let mut rd = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| Error::format(path, e.to_string()))?;
    let header = rd.headers().map_err(|e| Error::format(path, e.to_string()))?.clone();
    let col = |name: &str| header.iter().position(|h| h == name);
    let (Some(ci), Some(cx), Some(cy)) = (col("traj"), col("x"), col("y")) else { return Err(not_log()) };
    if col("time").is_none() {
        return Err(not_log());
    }
    let cyaw = col("yaw");
    let mut by: BTreeMap<u32, Vec<Pose>> = Default::default();
    for (n, rec) in rd.records().enumerate() {
        let line = n + 2;
        let rec = rec.map_err(|e| Error::format(path, format!("line {line}: {e}")))?;
        let num = |i: usize, what: &str| -> Result<f64> {
            let raw = rec.get(i).unwrap_or("");
            raw.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| Error::format(path, format!("line {line}: {what} is {raw:?}, not a finite number")))
        };
        let id: u32 = rec
            .get(ci)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| Error::format(path, format!("line {line}: traj is not an id")))?;
        let yaw = match cyaw {
            Some(c) => num(c, "yaw")?,
            None => 0.0,
        };
        by.entry(id).or_default().push(scale.to_grid(num(cx, "x")?, num(cy, "y")?, yaw));
    }
    Ok(TrajectorySet::new(by.into_iter().map(|(id, poses)| Trajectory { id, poses }).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_value_in_a_flight_log_is_named_with_its_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("flown.csv");
        std::fs::write(
            &f,
            format!("{HEADER}\n0,0.0,1,2,30,0,0,0,0,0,0.5,1,1,1,1\n0,0.1,NaN,2,30,0,0,0,0,0,0.5,1,1,1,1\n"),
        )
        .unwrap();
        let s = crate::units::GridScale::new(1.0, [0.0, 10.0]).unwrap();
        let e = read_flown_poses(&f, &s).unwrap_err().to_string();
        assert!(e.contains("line 3: x is \"NaN\""), "{e}");
        std::fs::write(&f, format!("{HEADER}\n0,0.0,1,2,30,0,0,0,0,0,0.5,1,1,1,1\n")).unwrap();
        let t = read_flown_poses(&f, &s).unwrap();
        let p = t.trajectories[0].poses[0];
        assert_eq!((p.x, p.y, p.theta), (1.0, 8.0, -0.5));
    }
}
