//! The paper's metrics: P_det, C, eta per trajectory; V_union, V_total, V_redundant, R for
//! the team.

pub mod benchmark;
pub mod detect;
pub mod plot;

use serde::Serialize;

/// The area under the ROC curve of scores `pos` (positives) against `neg`: the probability
/// that a random positive scores above a random negative, ties counting a half (the
/// Mann-Whitney statistic). NaN where either side is empty.
pub fn auc(pos: &[f64], neg: &[f64]) -> f64 {
    if pos.is_empty() || neg.is_empty() {
        return f64::NAN;
    }
    let mut all: Vec<(f64, bool)> = pos.iter().map(|&v| (v, true)).chain(neg.iter().map(|&v| (v, false))).collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    // sum of the positives' ranks (1-based), tied runs sharing their mean rank
    let mut rank_sum = 0.0;
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j < all.len() && all[j].0 == all[i].0 {
            j += 1;
        }
        let mean_rank = (i + 1 + j) as f64 / 2.0;
        rank_sum += mean_rank * all[i..j].iter().filter(|x| x.1).count() as f64;
        i = j;
    }
    let (np, nn) = (pos.len() as f64, neg.len() as f64);
    (rank_sum - np * (np + 1.0) / 2.0) / (np * nn)
}

use crate::reference::visibility::VisSums;
use crate::sensor::Sensor;
use crate::trajectory::TrajectorySet;

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SensorReport {
    pub r_max: f64,
    pub fov_deg: f64,
    pub k_r: f64,
    pub k_theta: f64,
}

impl From<&Sensor> for SensorReport {
    fn from(s: &Sensor) -> Self {
        SensorReport { r_max: s.r_max, fov_deg: s.fov_deg, k_r: s.k_r, k_theta: s.k_theta }
    }
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TrajectoryMetrics {
    pub traj: u32,
    pub poses: usize,
    /// sum(B V_b) / sum(B); 0 for an all-zero belief.
    pub p_det: f64,
    /// Sum of segment lengths in px.
    pub path_length: f64,
    /// mean V_b over all H x W cells (removed cells included: visibility is geometric).
    pub coverage: f64,
    /// p_det / path_length; null for a path of length 0.
    pub efficiency: Option<f64>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct UnionMetrics {
    pub p_det: f64,
    pub coverage: f64,
    pub v_total: f64,
    pub v_redundant: f64,
    /// v_redundant / v_total; 0 when nothing is seen.
    pub redundancy: f64,
    /// Total path length of the team in px.
    pub path_length: f64,
    /// J = sum(B V_union) / (sum B + eps), the objective whose gradient the planner follows.
    pub objective: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Metrics {
    pub sensor: SensorReport,
    pub height: usize,
    pub width: usize,
    pub per_trajectory: Vec<TrajectoryMetrics>,
    pub union: UnionMetrics,
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 {
        a / b
    } else {
        0.0
    }
}

impl Metrics {
    pub fn from_sums(sums: &VisSums, trajs: &TrajectorySet, sensor: &Sensor, height: usize, width: usize) -> Self {
        let cells = (height * width) as f64;
        let per_trajectory: Vec<TrajectoryMetrics> = trajs
            .trajectories
            .iter()
            .zip(&sums.per_traj)
            .map(|(t, &(bv, v))| {
                let p_det = ratio(bv, sums.belief);
                let len = t.path_length();
                TrajectoryMetrics {
                    traj: t.id,
                    poses: t.poses.len(),
                    p_det,
                    path_length: len,
                    coverage: v / cells,
                    efficiency: (len > 0.0).then(|| p_det / len),
                }
            })
            .collect();
        let v_total: f64 = sums.per_traj.iter().map(|p| p.1).sum();
        let v_redundant = (v_total - sums.union_v).max(0.0);
        Metrics {
            sensor: sensor.into(),
            height,
            width,
            union: UnionMetrics {
                p_det: ratio(sums.union_bv, sums.belief),
                coverage: sums.union_v / cells,
                v_total,
                v_redundant,
                redundancy: ratio(v_redundant, v_total),
                path_length: per_trajectory.iter().map(|t| t.path_length).sum(),
                objective: sums.objective(),
            },
            per_trajectory,
        }
    }

    /// A readable table for terminals.
    pub fn table(&self) -> String {
        let s = &self.sensor;
        let mut out = format!(
            "sensor: r_max {} px, fov {} deg, k_r {}, k_theta {}   map {} x {}\n\n",
            s.r_max, s.fov_deg, s.k_r, s.k_theta, self.height, self.width
        );
        out.push_str(&format!(
            "{:>6} {:>6} {:>10} {:>12} {:>10} {:>14}\n",
            "traj", "poses", "P_det", "path [px]", "coverage", "eta x 1e4"
        ));
        for t in &self.per_trajectory {
            let eff = t.efficiency.map(|e| format!("{:.3}", e * 1e4)).unwrap_or_else(|| "-".into());
            out.push_str(&format!(
                "{:>6} {:>6} {:>10.4} {:>12.2} {:>10.4} {:>14}\n",
                t.traj, t.poses, t.p_det, t.path_length, t.coverage, eff
            ));
        }
        let u = &self.union;
        out.push_str(&format!(
            "\nunion: P_det {:.4}  coverage {:.4}  V_total {:.1}  V_redundant {:.1}  redundancy {:.4}  J {:.4}\n",
            u.p_det, u.coverage, u.v_total, u.v_redundant, u.redundancy, u.objective
        ));
        out
    }
}

#[cfg(test)]
mod auc_tests {
    use super::auc;

    #[test]
    fn auc_counts_ordered_pairs_and_ties_as_a_half() {
        assert_eq!(auc(&[3.0, 4.0], &[1.0, 2.0]), 1.0);
        assert_eq!(auc(&[1.0, 2.0], &[3.0, 4.0]), 0.0);
        // pairs: (2,1) win, (2,3) loss, (5,1) win, (5,3) win -> 3 of 4
        assert_eq!(auc(&[2.0, 5.0], &[1.0, 3.0]), 0.75);
        assert_eq!(auc(&[1.0], &[1.0, 1.0]), 0.5);
        assert!(auc(&[], &[1.0]).is_nan());
    }
}
