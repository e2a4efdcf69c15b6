//! Trajectory CSV files: `traj,t,x,y,theta`, one row per pose, grid frame.

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Error, Result};
use crate::trajectory::{Pose, Trajectory, TrajectorySet};

const HEADER: [&str; 5] = ["traj", "t", "x", "y", "theta"];

impl TrajectorySet {
    /// Reads `traj,t,x,y,theta` (extra columns are ignored; rows in any order). Every
    /// trajectory's t must run 0, 1, 2, ... without gaps or repeats.
    pub fn read_csv(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        Self::parse_csv(file, path)
    }

    pub fn parse_csv(reader: impl std::io::Read, path: &Path) -> Result<Self> {
        let mut rdr = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(reader);
        let headers = rdr.headers().map_err(|e| Error::format(path, format!("header: {e}")))?.clone();
        let col = |name: &str| {
            headers.iter().position(|h| h == name).ok_or_else(|| {
                Error::format(
                    path,
                    format!(
                        "missing column `{name}` (header must have traj,t,x,y,theta; found {:?})",
                        headers.iter().collect::<Vec<_>>()
                    ),
                )
            })
        };
        let (ci, ct, cx, cy, cth) = (col("traj")?, col("t")?, col("x")?, col("y")?, col("theta")?);
        let mut by_id: BTreeMap<u32, Vec<(u64, usize, Pose)>> = BTreeMap::new();
        for (n, rec) in rdr.records().enumerate() {
            let line = n + 2;
            let rec = rec.map_err(|e| Error::format(path, format!("line {line}: {e}")))?;
            let field = |c: usize, name: &str| -> Result<&str> {
                rec.get(c).ok_or_else(|| Error::format(path, format!("line {line}: no value for `{name}`")))
            };
            let int = |c: usize, name: &str| -> Result<u64> {
                let s = field(c, name)?;
                s.parse::<u64>().map_err(|_| {
                    Error::format(path, format!("line {line}: `{name}` = {s:?} is not a non-negative integer"))
                })
            };
            let float = |c: usize, name: &str| -> Result<f64> {
                let s = field(c, name)?;
                let v: f64 = s
                    .parse()
                    .map_err(|_| Error::format(path, format!("line {line}: `{name}` = {s:?} is not a number")))?;
                if !v.is_finite() {
                    return Err(Error::format(path, format!("line {line}: `{name}` = {s} is not finite")));
                }
                Ok(v)
            };
            let id = int(ci, "traj")?;
            let id =
                u32::try_from(id).map_err(|_| Error::format(path, format!("line {line}: traj id {id} too large")))?;
            let t = int(ct, "t")?;
            let pose = Pose::new(float(cx, "x")?, float(cy, "y")?, float(cth, "theta")?);
            by_id.entry(id).or_default().push((t, line, pose));
        }
        if by_id.is_empty() {
            return Err(Error::format(path, "no trajectory rows"));
        }
        let mut trajectories = Vec::with_capacity(by_id.len());
        for (id, mut rows) in by_id {
            rows.sort_by_key(|r| (r.0, r.1));
            for (want, (t, line, _)) in rows.iter().enumerate() {
                if *t != want as u64 {
                    let msg = if *t < want as u64 {
                        format!("line {line}: trajectory {id} repeats t = {t}")
                    } else {
                        format!("line {line}: trajectory {id} jumps to t = {t}; t = {want} is missing")
                    };
                    return Err(Error::format(path, msg));
                }
            }
            trajectories.push(Trajectory { id, poses: rows.into_iter().map(|r| r.2).collect() });
        }
        Ok(TrajectorySet { trajectories })
    }

    fn records(&self) -> impl Iterator<Item = [String; 5]> + '_ {
        self.trajectories.iter().flat_map(|tr| {
            tr.poses.iter().enumerate().map(move |(t, p)| {
                [tr.id.to_string(), t.to_string(), p.x.to_string(), p.y.to_string(), p.theta.to_string()]
            })
        })
    }

    /// Writes the CSV atomically (temporary file, then rename).
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        super::write_csv(path, &HEADER, self.records())
    }
}
