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

/// Writes `rows` (in the order given) atomically.
pub fn write(path: &Path, rows: impl IntoIterator<Item = Row>) -> Result<()> {
    let header: Vec<&str> = HEADER.split(',').collect();
    super::write_csv(
        path,
        &header,
        rows.into_iter().map(|r| {
            let mut f = vec![r.traj.to_string(), format!("{:.3}", r.time)];
            f.extend(r.p.iter().chain(&r.v).map(|x| format!("{x:.4}")));
            f.extend(r.euler.iter().map(|x| format!("{x:.5}")));
            f.extend(r.cmd.iter().map(|x| format!("{x:.4}")));
            f
        }),
    )
}

/// The flown positions back in grid px (`metres_per_px`, `origin` = the world position of cell
/// (0, 0)), one path per trajectory id, in id order.
pub fn read_flown(path: &Path, metres_per_px: f64, origin: [f64; 2]) -> Result<Vec<Vec<(f64, f64)>>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines();
    let header = lines.next().unwrap_or("");
    if !header.starts_with("traj,time,x,y,z") {
        return Err(Error::format(path, "not a flown-states CSV from `simulate` (header traj,time,x,y,z,...)"));
    }
    let mut by: BTreeMap<u64, Vec<(f64, f64)>> = Default::default();
    for (n, l) in lines.enumerate() {
        let f: Vec<&str> = l.split(',').collect();
        let parse = |i: usize| f.get(i).and_then(|v| v.trim().parse::<f64>().ok()).filter(|v| v.is_finite());
        let (Some(id), Some(x), Some(y)) = (f.first().and_then(|v| v.trim().parse::<u64>().ok()), parse(2), parse(3))
        else {
            return Err(Error::format(path, format!("line {}: expected traj,time,x,y,...", n + 2)));
        };
        by.entry(id).or_default().push(((x - origin[0]) / metres_per_px, (origin[1] - y) / metres_per_px));
    }
    Ok(by.into_values().collect())
}
