//! A soak (issue 28 point 11): the work `run` repeats, round after round, in one process:
//! a diffusion plan of a team on the shipped weights, its score on the GPU, and a GPU flight
//! of the team. After a warm-up, 40 more rounds must not grow the resident memory by more
//! than 24 MiB (llvmpipe's buffers live in host memory, so a round that leaked its network
//! activations, sampler state, score or flight buffers would show in VmRSS).

mod common;

use std::sync::Arc;

use diffippo_gpu::kernels::visibility::{run_visibility, VisRequest, VisibilityKernels};
use diffippo_gpu::model::unet::Weights;
use diffippo_gpu::planner::diffusion::{DiffusionPlanner, SampleOpts, Sampler};
use diffippo_gpu::planner::{random_starts, TeamPlanner};
use diffippo_gpu::sensor::Sensor;
use diffippo_gpu::sim::gpu::GpuSim;
use diffippo_gpu::sim::path::{lift, Lift, PathRef};
use diffippo_gpu::sim::Airframe;

/// Resident memory of this process, KiB (VmRSS).
fn rss_kib() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = s.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

#[test]
fn repeated_plans_scores_and_flights_in_one_process_do_not_grow() {
    let Some(engine) = common::engine() else { return };
    let engine = Arc::new(engine);
    let belief = diffippo_gpu::belief::synthetic::gaussians(96, 96, 4, 3);
    let opts = SampleOpts { sampler: Sampler::Ddim { steps: 4, eta: 0.0 }, horizon: 64, ..SampleOpts::default() };
    let planner = DiffusionPlanner::new(engine.clone(), Weights::shipped().unwrap(), opts, None);
    let vis = VisibilityKernels::new(&engine.ctx).unwrap();
    let af = Airframe::default();
    let round = |i: u64| {
        let starts = random_starts(96, 96, 3, i);
        let set = planner.plan(&belief, &starts, i).unwrap();
        let out = run_visibility(&engine.ctx, &vis, &belief, &set, Sensor::default(), VisRequest::default()).unwrap();
        assert!(out.sums.unwrap().union_bv.is_finite());
        let l = Lift { metres_per_px: 2.0, origin: [0.0, 0.0], altitude: 30.0 };
        let paths: Vec<PathRef> = set.trajectories.iter().map(|t| PathRef::new(lift(t, &l), 5.0, 2.0)).collect();
        let sim = GpuSim::with_paths(&engine, &af, &paths, 0.005, 20).unwrap();
        let log = sim.run(&engine.ctx, 50, true).unwrap();
        assert_eq!(log.len(), 50);
    };
    for i in 0..8 {
        round(i);
    }
    let before = rss_kib();
    for i in 8..48 {
        round(i);
    }
    let after = rss_kib();
    let grown = after.saturating_sub(before) as f64 / 1024.0;
    eprintln!(
        "resident memory: {:.0} MiB after the warm-up, {:.0} MiB after 40 more rounds",
        before as f64 / 1024.0,
        after as f64 / 1024.0
    );
    assert!(grown < 24.0, "40 rounds grew resident memory by {grown:.1} MiB");
}
