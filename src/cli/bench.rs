//! `diffippo-gpu bench visibility`: GPU kernels against the CPU twin on all cores, in one run.

use std::time::Instant;

use clap::{Args, Subcommand};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::belief::{synthetic, BeliefMap};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::kernels::visibility::{VisRequest, VisibilityKernels, VisibilityPlan};
use crate::reference;
use crate::sensor::Sensor;
use crate::trajectory::Pose;

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Visibility forward and forward+gradient: GPU vs the f64 CPU twin.
    Visibility(VisBenchArgs),
}

#[derive(Args, Debug, Clone)]
pub struct VisBenchArgs {
    /// Map size (square).
    #[arg(long, default_value_t = 256)]
    pub size: usize,
    /// Poses per trajectory.
    #[arg(long, default_value_t = 144)]
    pub t: usize,
    /// Team sizes to measure.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1, 5, 64])]
    pub k: Vec<usize>,
    /// Timed GPU repetitions (median reported).
    #[arg(long, default_value_t = 10)]
    pub repeats: usize,
    /// Timed CPU repetitions (median reported).
    #[arg(long, default_value_t = 3)]
    pub cpu_repeats: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
    /// Also time each kernel on its own (one submit per dispatch), printed to stderr.
    #[arg(long)]
    pub profile: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct VisBenchRow {
    pub k: usize,
    pub t: usize,
    pub size: usize,
    /// K * T * H * W: pose-cell pairs of the model (the kernels skip pairs beyond r_cut).
    pub pose_cells: u64,
    pub gpu_forward_ms: f64,
    pub gpu_forward_grad_ms: f64,
    pub cpu_forward_ms: f64,
    pub cpu_forward_grad_ms: f64,
    pub gpu_forward_pose_cells_per_s: f64,
    pub cpu_forward_pose_cells_per_s: f64,
    pub gpu_forward_grad_pose_cells_per_s: f64,
    pub cpu_forward_grad_pose_cells_per_s: f64,
    /// CPU time / GPU time.
    pub speedup_forward: f64,
    pub speedup_forward_grad: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct VisBenchReport {
    pub adapter: String,
    pub cpu_threads: usize,
    pub rows: Vec<VisBenchRow>,
}

/// K seeded smooth random walks of T poses with ~6 px steps, kept inside the map.
pub fn random_walks(size: usize, k: usize, t: usize, seed: u64) -> Vec<Vec<Pose>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let m = (size - 1) as f64;
    (0..k)
        .map(|_| {
            let mut x = rng.random_range(0.0..m);
            let mut y = rng.random_range(0.0..m);
            let mut th: f64 = rng.random_range(-3.14..3.14);
            (0..t)
                .map(|_| {
                    let p = Pose::new(x, y, th);
                    th += rng.random_range(-0.3..0.3);
                    let (nx, ny) = (x + 6.0 * th.cos(), y + 6.0 * th.sin());
                    if nx < 0.0 || nx > m || ny < 0.0 || ny > m {
                        th += std::f64::consts::PI;
                    } else {
                        (x, y) = (nx, ny);
                    }
                    p
                })
                .collect()
        })
        .collect()
}

fn median_ms(mut f: impl FnMut() -> Result<()>, n: usize) -> Result<f64> {
    let mut v = Vec::with_capacity(n);
    for _ in 0..n.max(1) {
        let t0 = Instant::now();
        f()?;
        v.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    v.sort_by(|a, b| a.total_cmp(b));
    Ok(v[v.len() / 2])
}

pub fn visibility_bench(adapter: Option<&str>, a: &VisBenchArgs) -> Result<VisBenchReport> {
    if a.size < 16 || a.t == 0 || a.k.iter().any(|&k| k == 0) {
        return Err(Error::invalid("bench visibility", "need --size >= 16, --t >= 1 and every --k >= 1"));
    }
    let ctx = GpuContext::new(adapter)?;
    let kernels = VisibilityKernels::new(&ctx)?;
    let sensor = Sensor::default();
    let belief: BeliefMap = synthetic::gaussians(a.size, a.size, 6, a.seed);
    let bar = super::progress_bar(a.k.len() as u64, "team sizes");
    let mut rows = Vec::new();
    for &k in &a.k {
        bar.set_message(format!("K = {k}"));
        let trajs = random_walks(a.size, k, a.t, a.seed + k as u64);
        let plan = VisibilityPlan::new(&ctx, &kernels, &belief, &vec![a.t; k], sensor, None)?;
        let flat: Vec<Pose> = trajs.iter().flatten().copied().collect();
        plan.set_poses(&ctx, &flat)?;
        let fwd = VisRequest::default();
        let grad = VisRequest { gradient: true, ..Default::default() };
        for _ in 0..2 {
            plan.execute(&ctx, &kernels, grad)?;
        }
        if a.profile {
            for _ in 0..3 {
                let prof = plan.profile(&ctx, &kernels, true)?;
                let line: Vec<String> = prof.iter().map(|(n, t)| format!("{n} {t:.2}ms")).collect();
                eprintln!("K = {k}: {}", line.join(", "));
            }
        }
        let g_f = median_ms(|| plan.execute(&ctx, &kernels, fwd).map(|_| ()), a.repeats)?;
        let g_g = median_ms(|| plan.execute(&ctx, &kernels, grad).map(|_| ()), a.repeats)?;
        let c_f = median_ms(
            || {
                std::hint::black_box(reference::visibility::forward(&belief, &trajs, &sensor));
                Ok(())
            },
            a.cpu_repeats,
        )?;
        let c_g = median_ms(
            || {
                let f = reference::visibility::forward(&belief, &trajs, &sensor);
                std::hint::black_box(reference::visibility::gradient(&belief, &trajs, &sensor, &f));
                Ok(())
            },
            a.cpu_repeats,
        )?;
        let pc = (k * a.t * a.size * a.size) as u64;
        rows.push(VisBenchRow {
            k,
            t: a.t,
            size: a.size,
            pose_cells: pc,
            gpu_forward_ms: g_f,
            gpu_forward_grad_ms: g_g,
            cpu_forward_ms: c_f,
            cpu_forward_grad_ms: c_g,
            gpu_forward_pose_cells_per_s: pc as f64 / (g_f * 1e-3),
            cpu_forward_pose_cells_per_s: pc as f64 / (c_f * 1e-3),
            gpu_forward_grad_pose_cells_per_s: pc as f64 / (g_g * 1e-3),
            cpu_forward_grad_pose_cells_per_s: pc as f64 / (c_g * 1e-3),
            speedup_forward: c_f / g_f,
            speedup_forward_grad: c_g / g_g,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(VisBenchReport { adapter: ctx.adapter_label(), cpu_threads: rayon::current_num_threads(), rows })
}

pub fn print_report(r: &VisBenchReport) {
    println!("adapter: {}   CPU twin: f64 on {} threads", r.adapter, r.cpu_threads);
    println!(
        "{:>4} {:>5} {:>6} {:>10} {:>12} {:>10} {:>12} {:>8} {:>8} {:>14}",
        "K", "T", "size", "gpu fwd", "gpu fwd+grad", "cpu fwd", "cpu fwd+grad", "x fwd", "x grad", "GPU pose-cell/s"
    );
    for w in &r.rows {
        println!(
            "{:>4} {:>5} {:>6} {:>8.2}ms {:>10.2}ms {:>8.2}ms {:>10.2}ms {:>8.1} {:>8.1} {:>14.3e}",
            w.k,
            w.t,
            w.size,
            w.gpu_forward_ms,
            w.gpu_forward_grad_ms,
            w.cpu_forward_ms,
            w.cpu_forward_grad_ms,
            w.speedup_forward,
            w.speedup_forward_grad,
            w.gpu_forward_grad_pose_cells_per_s
        );
    }
}

pub fn run(adapter: Option<&str>, cmd: &BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Visibility(a) => {
            let r = visibility_bench(adapter, a)?;
            if a.json {
                let s = serde_json::to_string_pretty(&r).map_err(|e| Error::invalid("json", e.to_string()))?;
                println!("{s}");
            } else {
                print_report(&r);
            }
            Ok(())
        }
    }
}
