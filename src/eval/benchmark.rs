//! The benchmark suite: every planner on every map of a dataset, scored with the visibility
//! metric, written as a per-map CSV, a markdown report shaped like the paper's Tables I and
//! II, and PNG plots.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::eval::Metrics;
use crate::io::atomic_write;
use crate::map::BeliefMap;
use crate::planner::{random_starts, TeamPlanner};
use crate::reference::visibility::VisSums;
use crate::sensor::Sensor;
use crate::trajectory::TrajectorySet;

/// One dataset map from the manifest(s).
#[derive(Debug, Clone)]
pub struct MapRef {
    pub path: PathBuf,
    pub name: String,
    pub kind: String,
    pub index: usize,
}

/// Reads every `manifest*.jsonl` of `dir` (shards concatenate), in index order.
pub fn read_manifests(dir: &Path) -> Result<Vec<MapRef>> {
    let files = crate::io::shard_files(dir, "manifest", ".jsonl", "make them with `diffippo-gpu dataset`")?;
    let mut maps = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(&f).map_err(|e| Error::io(&f, e))?;
        for (n, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let v: serde_json::Value =
                serde_json::from_str(line).map_err(|e| Error::format(&f, format!("line {}: {e}", n + 1)))?;
            let file = v["file"].as_str().ok_or_else(|| Error::format(&f, format!("line {}: no `file`", n + 1)))?;
            maps.push(MapRef {
                path: dir.join(file),
                name: Path::new(file).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
                kind: v["kind"].as_str().unwrap_or("unknown").to_string(),
                index: v["index"].as_u64().unwrap_or(maps.len() as u64) as usize,
            });
        }
    }
    maps.sort_by_key(|m| (m.kind.clone(), m.index));
    // a map listed twice (a repeated line, or both manifest.jsonl and its shards' manifests
    // in one folder) is one map: scored once
    let before = maps.len();
    let mut seen = std::collections::HashSet::new();
    maps.retain(|m| seen.insert(m.path.clone()));
    if maps.len() < before {
        tracing::warn!(dir = %dir.display(), duplicates = before - maps.len(), "maps listed more than once are scored once");
    }
    Ok(maps)
}

/// One (map, planner, K) result (a line of per_map.csv).
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct Row {
    pub map: String,
    pub kind: String,
    pub planner: String,
    pub k: usize,
    /// Union P_det of the team (K = 1: the trajectory's).
    pub p_det: f64,
    /// Total path length of the team, px.
    pub path_length: f64,
    pub coverage: f64,
    /// p_det / path_length.
    pub efficiency: f64,
    pub avg_traj_p_det: f64,
    pub avg_traj_length: f64,
    pub redundancy: f64,
    pub planning_s: f64,
}

pub struct BenchmarkSpec<'a> {
    pub maps: Vec<MapRef>,
    pub planners: Vec<Box<dyn TeamPlanner + 'a>>,
    pub ks: Vec<usize>,
    pub sensor: Sensor,
    pub seed: u64,
}

/// Plans every (map, planner, K) in parallel over maps; `score` turns a plan into the
/// metric's sums (GPU or CPU twin). `progress` is told of each finished map.
pub fn run(
    spec: &BenchmarkSpec,
    score: &(dyn Fn(&BeliefMap, &TrajectorySet) -> Result<VisSums> + Sync),
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Row>> {
    let per_map: Vec<Vec<Row>> = spec
        .maps
        .par_iter()
        .map(|m| -> Result<Vec<Row>> {
            let belief = BeliefMap::load(&m.path)?;
            let mut rows = Vec::new();
            for p in &spec.planners {
                for &k in &spec.ks {
                    let seed = crate::seeds::map_seed(spec.seed, m.index);
                    let starts = random_starts(belief.height, belief.width, k, seed);
                    // the planner's own time: the diffusion planner's wait for its shared
                    // sampler (maps plan in parallel) is not planning
                    let (trajs, planning_s) = p.plan_measured(&belief, &starts, seed)?;
                    let sums = score(&belief, &trajs)?;
                    let mt = Metrics::from_sums(&sums, &trajs, &spec.sensor, belief.height, belief.width);
                    let u = &mt.union;
                    let kk = mt.per_trajectory.len().max(1) as f64;
                    rows.push(Row {
                        map: m.name.clone(),
                        kind: m.kind.clone(),
                        planner: p.name(),
                        k,
                        p_det: u.p_det,
                        path_length: u.path_length,
                        coverage: u.coverage,
                        efficiency: if u.path_length > 0.0 { u.p_det / u.path_length } else { 0.0 },
                        avg_traj_p_det: mt.per_trajectory.iter().map(|t| t.p_det).sum::<f64>() / kk,
                        avg_traj_length: mt.per_trajectory.iter().map(|t| t.path_length).sum::<f64>() / kk,
                        redundancy: u.redundancy,
                        planning_s,
                    });
                }
            }
            progress();
            Ok(rows)
        })
        .collect::<Result<_>>()?;
    Ok(per_map.into_iter().flatten().collect())
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

/// Means per group key of the rows that `keep`.
fn groups(
    rows: &[Row],
    keep: impl Fn(&Row) -> bool,
    key: impl Fn(&Row) -> (String, String),
) -> BTreeMap<(String, String), Vec<&Row>> {
    let mut g: BTreeMap<(String, String), Vec<&Row>> = BTreeMap::new();
    for r in rows.iter().filter(|r| keep(r)) {
        g.entry(key(r)).or_default().push(r);
    }
    g
}

/// The markdown report: Table I (K = 1, per dataset kind and all) and Table II (K > 1).
pub fn report(rows: &[Row], spec_line: &str) -> String {
    let mut s = format!("# Benchmark\n\n{spec_line}\n\n## Table I: single trajectory (K = 1)\n\n");
    s.push_str("| Dataset | Method | Norm. Det. | Path Len. | Norm. Cov. | Expl. Eff. x 1e4 | Planning time (s) | Maps |\n|---|---|---:|---:|---:|---:|---:|---:|\n");
    let single = |r: &Row| r.k == 1;
    let mut kinds: Vec<String> = rows.iter().filter(|r| single(r)).map(|r| r.kind.clone()).collect();
    kinds.sort();
    kinds.dedup();
    let mut sections: Vec<(String, Option<String>)> = kinds.iter().map(|k| (k.clone(), Some(k.clone()))).collect();
    sections.push(("all".into(), None));
    for (label, kind) in &sections {
        let g = groups(
            rows,
            |r| single(r) && kind.as_ref().is_none_or(|k| &r.kind == k),
            |r| (r.planner.clone(), String::new()),
        );
        for ((planner, _), rs) in g {
            s.push_str(&format!(
                "| {label} | {planner} | {:.4} | {:.2} | {:.4} | {:.2} | {:.3} | {} |\n",
                mean(rs.iter().map(|r| r.p_det)),
                mean(rs.iter().map(|r| r.path_length)),
                mean(rs.iter().map(|r| r.coverage)),
                mean(rs.iter().map(|r| r.efficiency)) * 1e4,
                mean(rs.iter().map(|r| r.planning_s)),
                rs.len()
            ));
        }
    }
    s.push_str(PAPER_TABLE_I);
    let teams: Vec<usize> = {
        let mut v: Vec<usize> = rows.iter().map(|r| r.k).filter(|&k| k > 1).collect();
        v.sort();
        v.dedup();
        v
    };
    if !teams.is_empty() {
        s.push_str("\n## Table II: teams (K > 1), all maps\n\n");
        s.push_str("| Config | Method | Avg. Norm. Det. | Avg. Path Len. | Norm. Det. | Redundancy | Expl. Eff. x 1e4 | Planning time (s) |\n|---|---|---:|---:|---:|---:|---:|---:|\n");
        for k in teams {
            let g = groups(rows, |r| r.k == k, |r| (r.planner.clone(), String::new()));
            for ((planner, _), rs) in g {
                s.push_str(&format!(
                    "| K = {k} | {planner} | {:.4} | {:.2} | {:.4} | {:.4} | {:.2} | {:.3} |\n",
                    mean(rs.iter().map(|r| r.avg_traj_p_det)),
                    mean(rs.iter().map(|r| r.avg_traj_length)),
                    mean(rs.iter().map(|r| r.p_det)),
                    mean(rs.iter().map(|r| r.redundancy)),
                    mean(rs.iter().map(|r| r.efficiency)) * 1e4,
                    mean(rs.iter().map(|r| r.planning_s)),
                ));
            }
        }
    }
    if rows.iter().any(|r| r.k > 1) {
        s.push_str(PAPER_TABLE_II);
    }
    s.push_str(
        "\nNorm. Det. = P_det of the union of the team; Path Len. = total length (px); Expl. Eff. = \
         Norm. Det. / total length; Avg. columns average over the team's trajectories. Planning time is \
         per (map, planner, K) task, with maps planned in parallel on all cores (the diffusion \
         planner's maps share its samplers, `--samplers`; a wait for one is not counted). \
         `+refine`: refined by the coverage gradient (`--refine`); `+bestN`: the best of N sampled \
         teams (`--candidates`).\n",
    );
    s
}

/// The paper's Table I (its "All" is blobs and Gaussians together), printed beside ours.
const PAPER_TABLE_I: &str = "\nThe paper's Table I, for comparison (its \"All\" is blobs and Gaussians together):\n\n\
| Dataset | Method | Norm. Det. | Path Len. | Norm. Cov. | Expl. Eff. x 1e4 |\n|---|---|---:|---:|---:|---:|\n\
| All | Diff-IPPO | 0.8149 | 842.72 | 0.3917 | 9.87 |\n\
| All | AID (belief map input) | 0.6667 | 746.49 | 0.3790 | 8.92 |\n\
| All | TIGRIS-inspired | 0.8189 | 841.57 | 0.3090 | 9.95 |\n\
| Blobs | Diff-IPPO | 0.8595 | 910.75 | 0.4106 | 9.52 |\n\
| Blobs | AID (belief map input) | 0.7669 | 750.61 | 0.3693 | 10.22 |\n\
| Blobs | TIGRIS-inspired | 0.7412 | 868.81 | 0.3339 | 8.65 |\n\
| Gaussians | Diff-IPPO | 0.8655 | 745.02 | 0.3425 | 12.24 |\n\
| Gaussians | AID (belief map input) | 0.6701 | 742.63 | 0.3437 | 9.02 |\n\
| Gaussians | TIGRIS-inspired | 0.8881 | 617.98 | 0.2364 | 15.19 |\n";

/// The paper's Table II.
const PAPER_TABLE_II: &str = "\nThe paper's Table II, for comparison:\n\n\
| Config | Method | Avg. Norm. Det. | Avg. Path Len. | Norm. Det. | Redundancy | Expl. Eff. x 1e4 |\n|---|---|---:|---:|---:|---:|---:|\n\
| K = 3 | AID | 0.6301 | 742.09 | 0.8402 | 0.4139 | 8.49 |\n\
| K = 3 | Diff-IPPO | 0.5750 | 471.64 | 0.9852 | 0.4006 | 12.56 |\n\
| K = 5 | AID | 0.5510 | 738.51 | 0.9078 | 0.5622 | 7.46 |\n\
| K = 5 | Diff-IPPO | 0.5692 | 500.71 | 0.9896 | 0.6229 | 11.63 |\n";

/// Reads every `per_map*.csv` of `dirs` (the outputs of `benchmark`, sharded or not).
pub fn read_rows(dirs: &[std::path::PathBuf]) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    for dir in dirs {
        let files = crate::io::shard_files(dir, "per_map", ".csv", "the output folder of `diffippo-gpu benchmark`")?;
        for f in files {
            let mut rd = csv::Reader::from_path(&f).map_err(|e| Error::format(&f, e.to_string()))?;
            for r in rd.deserialize() {
                rows.push(r.map_err(|e| Error::format(&f, e.to_string()))?);
            }
        }
    }
    Ok(rows)
}

/// Writes the rows as `csv_name` (per_map.csv, or per_map-I-of-N.csv for a shard), and
/// `report.md` and the plots into `out`.
pub fn write_outputs(
    rows: &[Row],
    spec_line: &str,
    out: &Path,
    csv_name: &str,
    figures: &super::plot::Figures,
) -> Result<()> {
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    crate::io::atomic_write(&out.join(csv_name), |w| {
        let mut wr = csv::Writer::from_writer(w);
        for r in rows {
            wr.serialize(r)?;
        }
        wr.flush()
    })?;
    let md = report(rows, spec_line);
    atomic_write(&out.join("report.md"), |w| w.write_all(md.as_bytes()))?;
    let planners: Vec<String> = {
        let mut v: Vec<String> = rows.iter().map(|r| r.planner.clone()).collect();
        v.sort();
        v.dedup();
        v
    };
    use super::plot::{mean_ci, Plot, Series};
    // detection against path length, one colour per planner (K = 1)
    let series: Vec<Series> = planners
        .iter()
        .map(|p| Series {
            name: p.clone(),
            points: rows.iter().filter(|r| &r.planner == p && r.k == 1).map(|r| (r.path_length, r.p_det)).collect(),
            intervals: None,
            line: false,
        })
        .collect();
    if series.iter().any(|s| !s.points.is_empty()) {
        let plot = Plot {
            title: "Detection against path length (one drone, one point per map)".into(),
            x_label: "path length, px".into(),
            y_label: "P_det".into(),
            series,
            integer_x: false,
        };
        figures.save(&plot, &out.join("detection_vs_length"))?;
    }
    let ks: Vec<usize> = {
        let mut v: Vec<usize> = rows.iter().map(|r| r.k).collect();
        v.sort();
        v.dedup();
        v
    };
    if ks.len() > 1 {
        for (file, title, y, f) in [
            (
                "detection_vs_k",
                "Team detection by team size (mean over maps, 95 % interval)",
                "union P_det",
                (|r: &Row| r.p_det) as fn(&Row) -> f64,
            ),
            ("redundancy_vs_k", "Redundancy by team size (mean over maps, 95 % interval)", "redundancy", |r: &Row| {
                r.redundancy
            }),
        ] {
            let series: Vec<Series> = planners
                .iter()
                .map(|p| {
                    let stats: Vec<(f64, (f64, (f64, f64)))> = ks
                        .iter()
                        .map(|&k| {
                            let v: Vec<f64> = rows.iter().filter(|r| &r.planner == p && r.k == k).map(f).collect();
                            (k as f64, mean_ci(&v))
                        })
                        .collect();
                    Series {
                        name: p.clone(),
                        points: stats.iter().map(|(k, (m, _))| (*k, *m)).collect(),
                        intervals: Some(stats.iter().map(|(_, (_, i))| *i).collect()),
                        line: true,
                    }
                })
                .collect();
            let plot =
                Plot { title: title.into(), x_label: "drones".into(), y_label: y.into(), series, integer_x: true };
            figures.save(&plot, &out.join(file))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod csv_tests {
    use super::*;

    #[test]
    fn a_map_listed_twice_or_in_both_manifest_forms_is_one_map() {
        let dir = tempfile::tempdir().unwrap();
        let line = |i: usize| format!("{{\"file\": \"maps/m{i}.npy\", \"kind\": \"blobs\", \"index\": {i}}}\n");
        std::fs::write(dir.path().join("manifest.jsonl"), format!("{}{}{}", line(0), line(1), line(1))).unwrap();
        std::fs::write(dir.path().join("manifest-0-of-2.jsonl"), line(0)).unwrap();
        std::fs::write(dir.path().join("manifest-1-of-2.jsonl"), format!("{}{}", line(1), line(2))).unwrap();
        let maps = read_manifests(dir.path()).unwrap();
        let names: Vec<&str> = maps.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, ["m0", "m1", "m2"]);
    }

    #[test]
    fn per_map_rows_with_commas_and_quotes_in_names_read_back_as_written() {
        let dir = tempfile::tempdir().unwrap();
        let row = |map: &str, k| Row {
            map: map.into(),
            kind: "blobs".into(),
            planner: "tigris".into(),
            k,
            p_det: 0.25,
            path_length: 850.5,
            coverage: 0.5,
            efficiency: 0.25 / 850.5,
            avg_traj_p_det: 0.2,
            avg_traj_length: 425.25,
            redundancy: 0.1,
            planning_s: 1.5,
        };
        let rows = vec![row("maps/a,b \"quoted\".npy", 1), row("plain.npy", 3)];
        write_outputs(&rows, "test", dir.path(), "per_map.csv", &Default::default()).unwrap();
        let back = read_rows(&[dir.path().to_path_buf()]).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].map, rows[0].map);
        assert_eq!((back[1].k, back[1].path_length, back[1].efficiency), (3, 850.5, 0.25 / 850.5));
        let text = std::fs::read_to_string(dir.path().join("per_map.csv")).unwrap();
        assert!(text.starts_with("map,kind,planner,k,p_det"), "{text}");
    }
}
