//! `diffippo-gpu bench ...`: GPU kernels against their CPU twins or references on all cores, in one run.

use std::time::Instant;

use clap::{Args, Subcommand};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::belief::synthetic;
use crate::error::{Error, Result};
use crate::gpu::{Engine, GpuContext, LazyEngine};
use crate::kernels::nn::{Graph, NnKernels};
use crate::kernels::visibility::{VisRequest, VisibilityKernels, VisibilityPlan};
use crate::map::BeliefMap;
use crate::reference;
use crate::sensor::Sensor;
use crate::trajectory::Pose;

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Visibility forward and forward+gradient: GPU vs the f64 CPU twin.
    Visibility(VisBenchArgs),
    /// One network evaluation of the diffusion UNet (authors' size, random weights): GPU vs
    /// the candle CPU reference.
    Unet(UnetBenchArgs),
    /// Whole diffusion plans (encoders, sampling, guidance): GPU vs the candle CPU reference.
    Plan(PlanBenchArgs),
    /// N quadrotors flying to setpoints: GPU drone-steps per second and real-time factor,
    /// against the f64 CPU model on one thread and on all cores.
    Sim(SimBenchArgs),
    /// CLIP towers (ViT-B/32 size with random weights, or the shipped CLIP) and a whole
    /// belief map: GPU vs candle-transformers on the CPU.
    Clip(ClipBenchArgs),
    /// Procedural worlds (`world`): generation and file encoding on all cores and on one
    /// thread, per style, checking the bytes agree.
    World(WorldBenchArgs),
    /// One linear layer (the network kernels' GEMM path on this adapter) against candle's CPU
    /// matmul of the same shape, best of --repeats each, with the largest difference.
    Gemm(GemmBenchArgs),
    /// One training step (noise and smoothness losses, backward, AdamW) of the diffusion
    /// network in candle on the CPU: ms per sample.
    Train(TrainBenchArgs),
    /// One training step (SigLIP loss, backward, AdamW) of a project-size CLIP in candle on
    /// the CPU, and its image tower's forward alone: ms per step and per window.
    TrainClip(TrainClipBenchArgs),
}

#[derive(Args, Debug, Clone)]
pub struct TrainClipBenchArgs {
    /// Image-caption pairs per step.
    #[arg(long, default_value_t = 256, value_parser = crate::limits::parse::batch)]
    pub batch: usize,
    /// Width of both towers.
    #[arg(long, default_value_t = 128)]
    pub hidden: usize,
    /// Image tower layers.
    #[arg(long, default_value_t = 4)]
    pub layers: usize,
    /// Text tower layers.
    #[arg(long, default_value_t = 3)]
    pub text_layers: usize,
    /// Attention heads of both towers.
    #[arg(long, default_value_t = 4)]
    pub heads: usize,
    /// Image side, pixels.
    #[arg(long, default_value_t = 64)]
    pub res: usize,
    /// Patch side, pixels.
    #[arg(long, default_value_t = 8)]
    pub patch: usize,
    /// Text context, tokens.
    #[arg(long, default_value_t = 16)]
    pub context: usize,
    /// Tokenizer vocabulary size.
    #[arg(long, default_value_t = 1024)]
    pub vocab: usize,
    /// Timed steps (after one untimed); the median is reported.
    #[arg(long, default_value_t = 3)]
    pub steps: usize,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrainClipBenchReport {
    pub device: String,
    pub cpu_threads: usize,
    pub size: crate::train::clip::ClipSize,
    pub n_params: usize,
    pub batch: usize,
    pub step_ms: f64,
    pub ms_per_pair: f64,
    /// The image tower's forward alone (no gradient), per window.
    pub image_forward_ms_per_window: f64,
}

/// CLIP training steps on random windows and token ids.
pub fn train_clip_bench(a: &TrainClipBenchArgs) -> Result<TrainClipBenchReport> {
    use crate::train::clip::{ClipBatch, ClipSize, ClipTrainer};
    if a.batch < 2 || a.steps == 0 || a.vocab < 4 {
        return Err(Error::invalid("bench train-clip", "need --batch >= 2, --steps >= 1, --vocab >= 4"));
    }
    crate::train::keep_freed_memory();
    let size = ClipSize {
        hidden: a.hidden,
        layers: a.layers,
        text_layers: a.text_layers,
        heads: a.heads,
        res: a.res,
        patch: a.patch,
        context: a.context,
        projection: a.hidden,
    };
    let cfg = size.config(a.vocab)?;
    let w = crate::model::clip::ClipWeights::random(cfg, 0)?;
    let n_params = w.tensors.values().map(|t| t.data.len()).sum();
    let settings =
        crate::train::optim::OptimSettings { lr: 1e-4, warmup: 1, weight_decay: 0.0, clip: 1.0, ema_decay: 0.999 };
    let mut tr = ClipTrainer::new(&w, settings, true)?;
    let batch = ClipBatch::random(a.batch, a.res, a.context, a.vocab, 1)?;
    tr.step(&batch)?;
    let mut times = Vec::new();
    for _ in 0..a.steps {
        let t0 = Instant::now();
        tr.step(&batch)?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let mut fwd = Vec::new();
    for _ in 0..a.steps {
        let t0 = Instant::now();
        tr.image_features_detached(&batch.pixels)?;
        fwd.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let step_ms = median(&times);
    Ok(TrainClipBenchReport {
        device: "candle CPU".into(),
        cpu_threads: rayon::current_num_threads(),
        size,
        n_params,
        batch: a.batch,
        step_ms,
        ms_per_pair: step_ms / a.batch as f64,
        image_forward_ms_per_window: median(&fwd) / a.batch as f64,
    })
}

#[derive(Args, Debug, Clone)]
pub struct TrainBenchArgs {
    /// Samples per step.
    #[arg(long, default_value_t = 16, value_parser = crate::limits::parse::batch)]
    pub batch: usize,
    /// Poses per trajectory (a multiple of 8).
    #[arg(long, default_value_t = 144, value_parser = crate::limits::parse::horizon)]
    pub horizon: usize,
    /// Belief map size (square).
    #[arg(long, default_value_t = 256, value_parser = crate::limits::parse::grid_side)]
    pub size: usize,
    /// Timed steps (after one untimed); the median is reported.
    #[arg(long, default_value_t = 3)]
    pub steps: usize,
    /// Network size: paper (the authors'), small (the shipped planner's), tiny (smoke runs).
    #[arg(long, value_enum, default_value_t = crate::train::NetConfig::Paper)]
    pub config: crate::train::NetConfig,
    /// Leave the coverage loss out (the network's own cost alone).
    #[arg(long)]
    pub no_coverage: bool,
    /// Also time the same steps with candle's stock ops in place of the fused Mish, GroupNorm
    /// and FiLM ops, alternating step by step, and report the ratio.
    #[arg(long)]
    pub stock_ops: bool,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrainBenchReport {
    pub device: String,
    pub cpu_threads: usize,
    pub n_params: usize,
    pub batch: usize,
    pub horizon: usize,
    pub size: usize,
    pub step_ms: f64,
    pub ms_per_sample: f64,
    pub samples_per_s: f64,
    pub final_loss: f64,
    /// With `--stock-ops`: the median step with candle's stock ops, and its ratio to `step_ms`.
    pub stock_step_ms: Option<f64>,
    pub fused_speedup: Option<f64>,
}

/// Training steps of the diffusion network on random smooth trajectories and beliefs.
pub fn train_bench(a: &TrainBenchArgs) -> Result<TrainBenchReport> {
    use crate::model::unet::Weights;
    use crate::train::{Batch, Trainer};
    if a.batch == 0 || a.horizon < 8 || a.horizon % 8 != 0 || a.size < 16 || a.steps == 0 {
        return Err(Error::invalid(
            "bench train",
            "need --batch >= 1, --horizon a multiple of 8, --size >= 16, --steps >= 1",
        ));
    }
    crate::train::keep_freed_memory();
    let cfg = a.config.config(a.horizon);
    let weights = Weights::random(&cfg, 0)?;
    let dev = candle_core::Device::Cpu;
    let mut opts = crate::train::TrainOpts { lr: 1e-4, ..Default::default() };
    if a.no_coverage {
        opts.loss.coverage = 0.0;
    }
    let mut tr = Trainer::new(&weights, opts, &dev)?;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (b, t, n) = (a.batch, a.horizon, a.size);
    let mut x0 = Vec::with_capacity(b * t * 4);
    for _ in 0..b {
        let (x, y, th) =
            (rng.random_range(-0.4f32..0.4), rng.random_range(-0.4f32..0.4), rng.random_range(0.0f32..6.3));
        for s in 0..t {
            let d = s as f32 * 0.5 / t as f32;
            x0.extend([x + d * th.cos(), y + d * th.sin(), th.sin(), th.cos()]);
        }
    }
    let belief: Vec<f32> = (0..b).flat_map(|i| synthetic::gaussians(n, n, 4, i as u64).data).collect();
    let batch = Batch::new(&cfg, &x0, &belief, b, t, n, n, &dev)?;
    tr.step(&batch)?; // warm-up
    let stock = crate::model::unet::fused::use_stock_ops;
    if a.stock_ops {
        stock(true);
        let warm = tr.step(&batch);
        stock(false);
        warm?;
    }
    let (mut times, mut stock_times) = (Vec::new(), Vec::new());
    let mut last = 0.0;
    for _ in 0..a.steps {
        let t0 = Instant::now();
        last = tr.step(&batch)?.total;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        if a.stock_ops {
            stock(true);
            let t0 = Instant::now();
            let r = tr.step(&batch);
            stock(false);
            r?;
            stock_times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    let step_ms = median(&times);
    let stock_step_ms = a.stock_ops.then(|| median(&stock_times));
    Ok(TrainBenchReport {
        device: "candle CPU".into(),
        cpu_threads: rayon::current_num_threads(),
        n_params: weights.n_params(),
        batch: b,
        horizon: t,
        size: n,
        step_ms,
        ms_per_sample: step_ms / b as f64,
        samples_per_s: b as f64 * 1e3 / step_ms,
        final_loss: last,
        stock_step_ms,
        fused_speedup: stock_step_ms.map(|s| s / step_ms),
    })
}

#[derive(Args, Debug, Clone)]
pub struct GemmBenchArgs {
    /// Shapes as ROWSxINxOUT (y = x W^T, x rows x in, W out x in), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "800x768x3072,720x1280x256,720x768x128")]
    pub shapes: Vec<String>,
    /// Timed runs per shape and side (the best is reported).
    #[arg(long, default_value_t = 9)]
    pub repeats: usize,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct GemmBenchRow {
    pub rows: usize,
    pub inputs: usize,
    pub outputs: usize,
    pub gflop: f64,
    pub gpu_ms: f64,
    pub gpu_gflops: f64,
    pub cpu_ms: f64,
    pub cpu_gflops: f64,
    /// candle time over GPU time.
    pub ratio: f64,
    /// Largest |GPU - candle| over the largest |candle|.
    pub max_rel_diff: f64,
}

fn parse_shape(s: &str) -> Result<(usize, usize, usize)> {
    let bad = || Error::invalid("--shapes", format!("{s:?} is not ROWSxINxOUT with three positive integers"));
    let v: Vec<usize> = s.split('x').map(|p| p.trim().parse::<usize>().map_err(|_| bad())).collect::<Result<_>>()?;
    match v[..] {
        [r, i, o] if r > 0 && i > 0 && o > 0 => Ok((r, i, o)),
        _ => Err(bad()),
    }
}

fn gemm_bench(engine: &Engine, a: &GemmBenchArgs) -> Result<(String, String, Vec<GemmBenchRow>)> {
    use crate::gpu::{download, scratch, upload};
    use crate::kernels::nn::builder::{transpose_a, Builder};
    use crate::kernels::nn::GemmPath;
    if a.repeats == 0 {
        return Err(Error::invalid("--repeats", "must be at least 1"));
    }
    let shapes = a.shapes.iter().map(|s| parse_shape(s)).collect::<Result<Vec<_>>>()?;
    let ctx = &engine.ctx;
    for &(r, i, o) in &shapes {
        let what = format!("the {r}x{i}x{o} GEMM");
        for n in [r as f64 * i as f64, o as f64 * i as f64, r as f64 * o as f64] {
            crate::limits::gpu_bytes("shapes", 4.0 * n, ctx.max_binding(), &what)?;
        }
        // x, w and y on the host, twice over (candle's copies)
        let all = (r as f64 * i as f64 + o as f64 * i as f64 + r as f64 * o as f64) * 4.0 * 3.0;
        crate::limits::host_bytes("shapes", all, &what)?;
    }
    let kernels = NnKernels::new(ctx)?;
    let path = format!("{:?}{}", kernels.gemm, if kernels.subgroups { " (subgroups)" } else { "" });
    let dev = candle_core::Device::Cpu;
    let ce = |e: candle_core::Error| Error::invalid("candle", e.to_string());
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut out = Vec::new();
    for (rows, i, o) in shapes {
        let x: Vec<f32> = (0..rows * i).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let w: Vec<f32> = (0..o * i).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let wdata = if kernels.gemm == GemmPath::Direct { transpose_a(&w, &[o, i], false) } else { w.clone() };
        let mut bufs = std::collections::HashMap::new();
        bufs.insert("l.weight".to_string(), upload(ctx, "gemm weight", &wdata));
        let mut bl = Builder::new(ctx, &kernels, &bufs, 1);
        let xb = upload(ctx, "gemm x", &x);
        let y = scratch(ctx, "gemm y", rows * o);
        bl.linear("l", &xb, rows, 1, [i, 0, 1], i, o, &y, [o, 0, 1], 0, 0, None);
        // one untimed warm-up run on each side, then the best of --repeats
        let mut gpu = f64::MAX;
        for k in 0..=a.repeats {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            bl.graph.record(&kernels, &mut enc, 0..bl.graph.ops.len());
            let t = Instant::now();
            ctx.queue.submit([enc.finish()]);
            ctx.wait()?;
            if k > 0 {
                gpu = gpu.min(t.elapsed().as_secs_f64());
            }
        }
        let got = download(ctx, &y, rows * o)?;
        let xt = candle_core::Tensor::from_vec(x, (rows, i), &dev).map_err(ce)?;
        let wt = candle_core::Tensor::from_vec(w, (o, i), &dev).map_err(ce)?.t().map_err(ce)?;
        let mut cpu = f64::MAX;
        let mut r = None;
        for k in 0..=a.repeats {
            let t = Instant::now();
            r = Some(xt.matmul(&wt).map_err(ce)?);
            if k > 0 {
                cpu = cpu.min(t.elapsed().as_secs_f64());
            }
        }
        let r = r.ok_or_else(|| Error::invalid("--repeats", "no candle run"))?;
        let want = r.flatten_all().map_err(ce)?.to_vec1::<f32>().map_err(ce)?;
        let scale = want.iter().fold(0f64, |m, &v| m.max((v as f64).abs())).max(1e-30);
        let diff = got.iter().zip(&want).fold(0f64, |m, (&g, &c)| m.max((g as f64 - c as f64).abs()));
        let gflop = 2.0 * (rows * i * o) as f64 / 1e9;
        out.push(GemmBenchRow {
            rows,
            inputs: i,
            outputs: o,
            gflop,
            gpu_ms: gpu * 1e3,
            gpu_gflops: gflop / gpu,
            cpu_ms: cpu * 1e3,
            cpu_gflops: gflop / cpu,
            ratio: cpu / gpu,
            max_rel_diff: diff / scale,
        });
    }
    Ok((ctx.adapter_label(), path, out))
}

#[derive(Args, Debug, Clone)]
pub struct WorldBenchArgs {
    /// Side of the square world, metres.
    #[arg(long, default_value_t = 1000.0)]
    pub size_m: f64,
    /// Ground sampling distance, metres per pixel.
    #[arg(long, default_value_t = 1.0)]
    pub gsd: f64,
    /// Town styles to time, comma-separated (1 dense, 2 suburb, 3 industrial).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    pub styles: Vec<u8>,
    /// Seed: the same seed on the same adapter gives the same output.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Runs per measurement (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct WorldBenchRow {
    pub style: u8,
    pub pixels: usize,
    pub buildings: usize,
    pub generate_ms: f64,
    pub encode_ms: f64,
    pub generate_1thread_ms: f64,
    pub threads: usize,
    /// One thread over all cores, generation only.
    pub speedup: f64,
    pub mpx_per_s: f64,
    /// Same bytes from one thread and from all cores.
    pub identical: bool,
}

fn world_bench(a: &WorldBenchArgs) -> Result<Vec<WorldBenchRow>> {
    use crate::world::{generate, Style, WorldSpec};
    let one =
        rayon::ThreadPoolBuilder::new().num_threads(1).build().map_err(|e| Error::invalid("rayon", e.to_string()))?;
    let mut rows = Vec::new();
    for &n in &a.styles {
        let style = Style::from_number(n).ok_or_else(|| Error::invalid("--styles", format!("{n} is not 1, 2 or 3")))?;
        let spec = WorldSpec { seed: a.seed, size_m: a.size_m, gsd: a.gsd, style, fires: 1 };
        spec.validate()?;
        let w = generate(&spec)?;
        let files = w.encode()?;
        let generate_ms = median_ms(|| generate(&spec).map(|_| ()), a.repeat)?;
        let encode_ms = median_ms(|| w.encode().map(|_| ()), a.repeat)?;
        let generate_1thread_ms = one.install(|| median_ms(|| generate(&spec).map(|_| ()), a.repeat))?;
        let files1 = one.install(|| generate(&spec).and_then(|w| w.encode()))?;
        let px = w.width * w.height;
        rows.push(WorldBenchRow {
            style: n,
            pixels: px,
            buildings: w.meta.buildings.len(),
            generate_ms,
            encode_ms,
            generate_1thread_ms,
            threads: rayon::current_num_threads(),
            speedup: generate_1thread_ms / generate_ms,
            mpx_per_s: px as f64 / (generate_ms * 1e3),
            identical: files == files1,
        });
    }
    Ok(rows)
}

#[derive(Args, Debug, Clone)]
pub struct SimBenchArgs {
    /// Quadrotor counts to time, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,64,1024,16384", value_parser = crate::limits::parse::drones)]
    pub drones: Vec<usize>,
    /// Simulated seconds per run.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Integration step, s.
    #[arg(long, default_value_t = 0.002)]
    pub dt: f64,
    /// RK4 steps per dispatch (the log interval).
    #[arg(long, default_value_t = 250)]
    pub substeps: usize,
    /// CPU runs simulate this many seconds and are scaled (they are slow for many drones).
    #[arg(long, default_value_t = 1.0)]
    pub cpu_seconds: f64,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct SimBenchRow {
    pub drones: usize,
    pub gpu_s: f64,
    pub gpu_drone_steps_per_s: f64,
    pub gpu_realtime_factor: f64,
    pub cpu1_drone_steps_per_s: f64,
    pub cpun_drone_steps_per_s: f64,
    /// GPU against the CPU on all cores.
    pub speedup: f64,
}

pub fn sim_bench(engine: &Engine, a: &SimBenchArgs) -> Result<(String, Vec<SimBenchRow>)> {
    use crate::sim::{fly, gpu::GpuSim, Airframe, Setpoint, State};
    use rayon::prelude::*;
    if a.drones.is_empty()
        || a.drones.contains(&0)
        || !a.seconds.is_finite()
        || a.seconds <= 0.0
        || !a.dt.is_finite()
        || a.dt <= 0.0
        || a.substeps == 0
        || !a.cpu_seconds.is_finite()
        || a.cpu_seconds <= 0.0
    {
        return Err(Error::invalid("bench sim", "drones, seconds, dt, substeps and cpu-seconds must be positive"));
    }
    let steps = a.seconds / a.dt;
    if steps > crate::limits::MAX_SIM_STEPS {
        return Err(Error::invalid(
            "seconds",
            format!(
                "{} s at --dt {} is {steps:.2e} steps, past the {:.0e} a drone may take",
                a.seconds,
                a.dt,
                crate::limits::MAX_SIM_STEPS
            ),
        ));
    }
    let ctx = &engine.ctx;
    for &n in &a.drones {
        let states = n as f64 * (crate::sim::gpu::STATE_LEN * 4) as f64;
        crate::limits::gpu_bytes("drones", states, ctx.max_binding(), &format!("{n} drones' states"))?;
        crate::limits::host_bytes("drones", n as f64 * 400.0, &format!("{n} drones' states and setpoints"))?;
    }
    let af = Airframe::default();
    let mut rows = Vec::new();
    for &n in &a.drones {
        let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
        let states: Vec<State> = (0..n)
            .map(|_| State {
                p: [rng.random_range(-100.0..100.0), rng.random_range(-100.0..100.0), 30.0],
                ..Default::default()
            })
            .collect();
        let sps: Vec<Setpoint> = states
            .iter()
            .map(|s| Setpoint {
                p: [s.p[0] + rng.random_range(-10.0..10.0), s.p[1] + rng.random_range(-10.0..10.0), 30.0],
                ..Default::default()
            })
            .collect();
        let frames = ((a.seconds / a.dt) / a.substeps as f64).ceil() as usize;
        let sim = GpuSim::new(engine, &af, &states, &sps, a.dt, a.substeps)?;
        sim.run(ctx, 1, false)?; // warm-up
        let t0 = Instant::now();
        sim.run(ctx, frames, false)?;
        let gpu_s = t0.elapsed().as_secs_f64();
        let steps = (frames * a.substeps) as f64;
        let sim_s = steps * a.dt;
        let cpu_n = n.min(1024);
        let cpu_steps = (a.cpu_seconds / a.dt).round();
        let one = |d: usize| {
            let sp = sps[d];
            fly(&af, states[d], a.cpu_seconds, a.dt, usize::MAX, move |_| sp);
        };
        let t1 = Instant::now();
        (0..cpu_n.min(64)).for_each(one);
        let cpu1 = cpu_n.min(64) as f64 * cpu_steps / t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        (0..cpu_n).into_par_iter().for_each(one);
        let cpun = cpu_n as f64 * cpu_steps / t2.elapsed().as_secs_f64();
        let gpu_rate = n as f64 * steps / gpu_s;
        rows.push(SimBenchRow {
            drones: n,
            gpu_s,
            gpu_drone_steps_per_s: gpu_rate,
            gpu_realtime_factor: sim_s / gpu_s,
            cpu1_drone_steps_per_s: cpu1,
            cpun_drone_steps_per_s: cpun,
            speedup: gpu_rate / cpun,
        });
        tracing::info!(n, gpu_s, "sim timed");
    }
    Ok((ctx.adapter_label(), rows))
}

#[derive(Args, Debug, Clone)]
pub struct ClipBenchArgs {
    /// Which CLIP: vit-b32 (ViT-B/32 size, random weights) or shipped (weights/clip-aerial).
    #[arg(long, value_enum, default_value_t = ClipBenchModel::VitB32)]
    pub model: ClipBenchModel,
    /// Windows per vision batch.
    #[arg(long, default_value_t = 16, value_parser = crate::limits::parse::batch)]
    pub batch: usize,
    /// Side of the synthetic image of the whole-belief timing (0 = skip it).
    #[arg(long, default_value_t = 1000, value_parser = crate::limits::parse::image_side_or_none)]
    pub image: usize,
    /// Timed repetitions (the median is reported).
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Also time every kernel of one vision-tower run on its own (stderr).
    #[arg(long)]
    pub profile: bool,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ClipBenchModel {
    VitB32,
    Shipped,
}

#[derive(Debug, Clone, Serialize)]
pub struct ClipBenchReport {
    pub model: ClipBenchModel,
    pub image_size: usize,
    pub adapter: String,
    pub gemm_path: String,
    pub cpu_threads: usize,
    pub n_params: usize,
    pub batch: usize,
    pub gpu_vision_ms: f64,
    pub cpu_vision_ms: f64,
    pub gpu_crops_per_s: f64,
    pub cpu_crops_per_s: f64,
    pub gpu_text_ms: f64,
    pub cpu_text_ms: f64,
    /// Activation and scratch bytes of the vision tower's graph at this batch (weights not counted).
    pub vision_scratch_bytes: u64,
    pub belief_image: usize,
    pub belief_windows: usize,
    pub gpu_belief_s: Option<f64>,
    /// The belief map's parts: text encodings, windows (crops and vision tower), post-processing.
    pub belief_timings: Option<crate::belief::openvocab::BeliefTimings>,
    /// The vision tower with its dense head (every patch token through the value path).
    pub gpu_vision_dense_ms: f64,
    /// The same image's belief map with `belief`'s defaults (112 px windows, dense map 0.5).
    pub default_belief_s: Option<f64>,
    pub default_belief_timings: Option<crate::belief::openvocab::BeliefTimings>,
}

/// Times every dispatch of `graph` on its own (one submit each) and prints the sums per
/// kernel kind to stderr, each line starting with `what`; `-v` also logs every dispatch.
fn print_profile(what: &str, graph: &Graph, ctx: &GpuContext, kernels: &NnKernels) -> Result<()> {
    let mut by: std::collections::BTreeMap<String, (f64, usize)> = Default::default();
    for (label, kk, ms) in graph.profile(ctx, kernels)? {
        tracing::debug!(kernel = ?kk, label, ms, "dispatch timed");
        let e = by.entry(format!("{kk:?}")).or_default();
        e.0 += ms;
        e.1 += 1;
    }
    for (kk, (ms, n)) in by {
        eprintln!("{what}: {kk:<13} {ms:8.1} ms over {n} dispatches");
    }
    Ok(())
}

pub fn clip_bench(engine: &Engine, a: &ClipBenchArgs) -> Result<ClipBenchReport> {
    use crate::model::clip::candle::CandleClip;
    use crate::model::clip::gpu::GpuClip;
    use crate::model::clip::{ClipConfig, ClipWeights};
    if a.batch == 0 || (a.image != 0 && a.image < 224) {
        return Err(Error::invalid("bench clip", "--batch must be positive and --image 0 or at least 224"));
    }
    let ctx = &engine.ctx;
    let (w, shipped_tok) = match a.model {
        ClipBenchModel::VitB32 => (ClipWeights::random(ClipConfig::default(), 0)?, None),
        ClipBenchModel::Shipped => {
            let (w, tok) = crate::app::belief::load_clip(None)?;
            (w, Some(tok))
        }
    };
    let n_params = w.tensors.values().map(|t| t.data.len()).sum();
    let reference = CandleClip::new(&w)?;
    let (s, ctx_len, vocab) = (
        w.config.vision_config.image_size,
        w.config.text_config.max_position_embeddings,
        w.config.text_config.vocab_size as u32,
    );
    let clip = GpuClip::new(engine, w)?;
    let b = a.batch;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let pixels: Vec<f32> = (0..b * 3 * s * s).map(|_| rng.random_range(-1.5f32..1.5)).collect();
    let tower = clip.vision(ctx, b)?;
    clip.embed_images(ctx, &tower, &pixels)?;
    let gpu_vision_ms = median_ms(|| clip.embed_images(ctx, &tower, &pixels).map(|_| ()), a.repeats)?;
    if a.profile {
        print_profile(&format!("vision tower, {b} crops"), &tower.graph, ctx, clip.kernels())?;
    }
    let cpu_vision_ms = median_ms(|| reference.image_features(&pixels, b, 3, s).map(|_| ()), a.repeats.min(2))?;
    let dense_tower = clip.vision_dense(ctx, b)?;
    let dense_run = || clip.embed_images(ctx, &dense_tower, &pixels).and_then(|_| clip.read_dense(ctx, &dense_tower));
    dense_run()?;
    let gpu_vision_dense_ms = median_ms(|| dense_run().map(|_| ()), a.repeats)?;
    drop(dense_tower);
    let nt = 4;
    let ids: Vec<u32> = (0..nt * ctx_len)
        .map(|i| if i % ctx_len == ctx_len.min(11) - 1 { vocab - 1 } else { (i as u32 * 7919) % (vocab - 1) })
        .collect();
    let ttower = clip.text(ctx, nt, ctx_len)?;
    clip.embed_texts(ctx, &ttower, &ids)?;
    let gpu_text_ms = median_ms(|| clip.embed_texts(ctx, &ttower, &ids).map(|_| ()), a.repeats)?;
    let cpu_text_ms = median_ms(|| reference.text_features(&ids, nt, ctx_len).map(|_| ()), a.repeats.min(2))?;
    let (mut windows, mut gpu_belief_s, mut belief_timings) = (0, None, None);
    let (mut default_belief_s, mut default_belief_timings) = (None, None);
    if a.image > 0 {
        use crate::belief::openvocab::{generate, windows as wins, BeliefParams};
        let n = a.image;
        let rgb: Vec<f32> = (0..n * n * 3).map(|i| ((i * 2654435761usize) >> 13 & 255) as f32).collect();
        // built in, so that an installed binary runs it too
        let tok_json = include_bytes!("../../assets/tokenizer/tiny_clip_tokenizer.json");
        let tok_name = std::path::Path::new("the built-in tiny_clip_tokenizer.json");
        let tok = match shipped_tok {
            Some(t) => t,
            None => crate::model::clip::ClipTokenizer::from_bytes(tok_json, tok_name, 77)?,
        };
        let p = BeliefParams { batch: b, ..Default::default() };
        windows = wins(n, n, p.window, p.stride).len();
        let t0 = Instant::now();
        let (_, _, timings) = generate(ctx, &clip, &tok, &rgb, n, n, "burning building", &p)?;
        gpu_belief_s = Some(t0.elapsed().as_secs_f64());
        belief_timings = Some(timings);
        let window = crate::belief::openvocab::BELIEF_WINDOW;
        let p = BeliefParams { window, stride: window / 2, dense: crate::belief::openvocab::BELIEF_DENSE, ..p };
        let t0 = Instant::now();
        let (_, _, timings) = generate(ctx, &clip, &tok, &rgb, n, n, "burning building", &p)?;
        default_belief_s = Some(t0.elapsed().as_secs_f64());
        default_belief_timings = Some(timings);
    }
    Ok(ClipBenchReport {
        model: a.model,
        image_size: s,
        adapter: ctx.adapter_label(),
        gemm_path: format!("{:?}", crate::kernels::nn::GemmPath::for_adapter(ctx)),
        cpu_threads: rayon::current_num_threads(),
        n_params,
        batch: b,
        gpu_vision_ms,
        cpu_vision_ms,
        gpu_crops_per_s: b as f64 / gpu_vision_ms * 1e3,
        cpu_crops_per_s: b as f64 / cpu_vision_ms * 1e3,
        gpu_text_ms,
        cpu_text_ms,
        vision_scratch_bytes: tower.scratch_bytes,
        belief_image: a.image,
        belief_windows: windows,
        gpu_belief_s,
        belief_timings,
        gpu_vision_dense_ms,
        default_belief_s,
        default_belief_timings,
    })
}

#[derive(Args, Debug, Clone)]
pub struct UnetBenchArgs {
    /// Use the small test configuration instead of the authors' network (smoke runs).
    #[arg(long)]
    pub tiny: bool,
    /// Batch sizes (trajectories per plan).
    #[arg(long, value_delimiter = ',', default_value = "1,5,16", value_parser = crate::limits::parse::team)]
    pub k: Vec<usize>,
    /// Poses per trajectory (a multiple of 8).
    #[arg(long, default_value_t = 144, value_parser = crate::limits::parse::horizon)]
    pub horizon: usize,
    /// Belief map size (square).
    #[arg(long, default_value_t = 256, value_parser = crate::limits::parse::grid_side)]
    pub size: usize,
    /// Timed repetitions (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    /// Timed repetitions of the CPU reference.
    #[arg(long, default_value_t = 2)]
    pub cpu_repeats: usize,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Also time every kernel of one evaluation on its own (stderr).
    #[arg(long)]
    pub profile: bool,
    /// Also time a second network built with other kernel choices, comma-separated KEY=VALUE:
    /// winograd=auto|always|never|f4|f3, gemm=tiled|direct, subgroups=on|off, repeat=KERNEL+...
    /// (every dispatch of those kernels twice, so the difference is their in-graph cost). Its steps
    /// alternate with the default network's in --repeats pairs in this one process, so that a
    /// shared machine's drift falls on both alike; reports the median of the paired ratios.
    #[arg(long, value_name = "KEY=VALUE,...")]
    pub against: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct UnetBenchRow {
    pub k: usize,
    pub horizon: usize,
    pub gflop_per_step: f64,
    pub gpu_step_ms: f64,
    pub gpu_encode_ms: f64,
    /// Wall time of this K's first encoding and first step. On llvmpipe the first K's includes
    /// compiling every kernel that Mesa's shader cache does not hold yet (each is compiled at
    /// its first dispatch), so with `MESA_SHADER_CACHE_DISABLE=true` it is the cold start.
    pub gpu_first_ms: f64,
    pub gpu_gflops: f64,
    /// Process CPU time (all threads) per GPU step, the mean over the timed steps. On a CPU
    /// adapter such as llvmpipe this is the device's work, and it drifts far less than the
    /// wall time on a shared machine; on a real GPU it is the host's share. None where the
    /// platform has no getrusage.
    pub gpu_step_cpu_ms: Option<f64>,
    pub cpu_step_ms: f64,
    pub cpu_encode_ms: f64,
    pub cpu_gflops: f64,
    /// CPU step time / GPU step time.
    pub speedup_step: f64,
    /// The `--against` network, timed in pairs with this one.
    pub against: Option<AgainstRow>,
}

/// A second network's step against the default one's, from alternated pairs of steps.
#[derive(Debug, Clone, Serialize)]
pub struct AgainstRow {
    /// The `--against` choices.
    pub config: String,
    pub pairs: usize,
    /// Medians over the pairs of the default network's step and of the other's.
    pub base_step_ms: f64,
    pub gpu_step_ms: f64,
    /// The median of the pairs' ratios (other / default), and their quartiles.
    pub paired_ratio: f64,
    pub paired_ratio_q1: f64,
    pub paired_ratio_q3: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct UnetBenchReport {
    pub adapter: String,
    pub gemm_path: String,
    pub cpu_threads: usize,
    pub size: usize,
    pub n_params: usize,
    pub rows: Vec<UnetBenchRow>,
}

#[derive(Args, Debug, Clone)]
pub struct PlanBenchArgs {
    /// Use the small test configuration instead of the authors' network (smoke runs).
    #[arg(long)]
    pub tiny: bool,
    /// Trajectories per plan (team size).
    #[arg(long, value_delimiter = ',', default_value = "1,3,5,16", value_parser = crate::limits::parse::team)]
    pub k: Vec<usize>,
    /// Poses per trajectory (a multiple of 8).
    #[arg(long, value_delimiter = ',', default_value = "64,144", value_parser = crate::limits::parse::horizon)]
    pub horizon: Vec<usize>,
    /// Belief map side, cells (square).
    #[arg(long, default_value_t = 256, value_parser = crate::limits::parse::grid_side)]
    pub size: usize,
    /// Coverage guidance scale and period of every plan.
    #[arg(long, default_value_t = 0.5)]
    pub guidance_scale: f64,
    /// Apply the coverage guidance every N denoising steps.
    #[arg(long, default_value_t = 5)]
    pub guidance_every: usize,
    /// Steps of the CPU reference actually run per plan; its plan time is extrapolated to the
    /// full step count when smaller (all: run every step).
    #[arg(long, default_value_t = 10)]
    pub cpu_steps: usize,
    /// Skip the CPU reference.
    #[arg(long)]
    pub no_cpu: bool,
    /// Seed: the same seed on the same adapter gives the same output.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct PlanBenchRow {
    pub k: usize,
    pub horizon: usize,
    pub sampler: String,
    pub steps: usize,
    pub guided_steps: usize,
    /// Encoders + sampling + readback of one plan, s (network built beforehand).
    pub gpu_plan_s: f64,
    /// Process CPU time (all threads) of the GPU plan (see `UnetBenchRow::gpu_step_cpu_ms`).
    pub gpu_plan_cpu_s: Option<f64>,
    pub gpu_encode_s: f64,
    pub gpu_gflops: f64,
    pub cpu_plan_s: Option<f64>,
    /// The CPU time is the measured per-step time times the step count.
    pub cpu_extrapolated: bool,
    pub speedup: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PlanBenchReport {
    pub adapter: String,
    pub gemm_path: String,
    pub cpu_threads: usize,
    pub size: usize,
    pub guidance_scale: f64,
    pub guidance_every: usize,
    pub rows: Vec<PlanBenchRow>,
}

/// The kernel choices of `bench unet --against` (see [`UnetBenchArgs::against`]).
#[derive(Debug, Clone)]
pub struct Against {
    spec: String,
    winograd: Option<crate::kernels::nn::Winograd>,
    gemm: Option<crate::kernels::nn::GemmPath>,
    subgroups: bool,
    repeat: Vec<crate::kernels::nn::Kernel>,
}

impl Against {
    /// Parses comma-separated KEY=VALUE pairs; a bad one is an error naming the flag.
    pub fn parse(spec: &str) -> Result<Self> {
        use crate::kernels::nn::{GemmPath, Kernel, Winograd};
        use crate::named::Named;
        let bad = |m: String| Error::invalid("--against", m);
        let mut a = Against { spec: spec.to_string(), winograd: None, gemm: None, subgroups: true, repeat: Vec::new() };
        for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (key, value) = part.split_once('=').ok_or_else(|| bad(format!("{part:?} is not KEY=VALUE")))?;
            let one_of = |v: &str, names: String| bad(format!("{key}={v:?}: the value is one of {names}"));
            fn pick<T: Named>(v: &str, one_of: impl Fn(&str, String) -> Error) -> Result<T> {
                T::parse(v).ok_or_else(|| one_of(v, T::names()))
            }
            match key {
                "winograd" => a.winograd = Some(pick::<Winograd>(value, one_of)?),
                "gemm" => a.gemm = Some(pick::<GemmPath>(value, one_of)?),
                "subgroups" => {
                    a.subgroups = match value {
                        "on" => true,
                        "off" => false,
                        v => return Err(one_of(v, "on, off".into())),
                    }
                }
                "repeat" => {
                    for name in value.split('+') {
                        a.repeat.push(Kernel::from_name(name).ok_or_else(|| one_of(name, Kernel::names().join(", ")))?);
                    }
                }
                _ => return Err(bad(format!("unknown key {key:?} (winograd, gemm, subgroups, repeat)"))),
            }
        }
        Ok(a)
    }

    /// The engine's network kernels with these choices, as a second set.
    pub fn kernels(&self, engine: &Engine) -> Result<crate::kernels::nn::NnKernels> {
        use crate::kernels::nn::{NnKernels, NnOptions};
        let base = engine.options::<NnKernels>();
        let options = NnOptions {
            gemm: self.gemm.or(base.gemm),
            winograd: self.winograd.unwrap_or(base.winograd),
            subgroups: self.subgroups,
        };
        <NnKernels as crate::gpu::KernelSet>::build(&engine.ctx, &options)
    }
}

/// `ops` in order, those of the kernels in `repeat` twice in a row (`bench unet --against
/// repeat=KERNEL+...`: the paired difference in step time is then their in-graph cost; the
/// second dispatch may read its own output, so the results are only good for timing).
pub fn repeated<'a>(
    ops: &'a [crate::kernels::nn::Op],
    repeat: &'a [crate::kernels::nn::Kernel],
) -> impl Iterator<Item = &'a crate::kernels::nn::Op> + 'a {
    ops.iter().flat_map(move |op| std::iter::repeat_n(op, 1 + repeat.contains(&op.kernel) as usize))
}

/// One network evaluation of `net`, dispatching the kernels of `repeat` twice: record,
/// submit, wait.
fn one_step(
    ctx: &GpuContext,
    net: &crate::model::unet::GpuUnet,
    kernels: &crate::kernels::nn::NnKernels,
    repeat: &[crate::kernels::nn::Kernel],
) -> Result<()> {
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    net.record_cond(&mut enc);
    crate::kernels::nn::record_ops(kernels, &mut enc, repeated(&net.step.ops, repeat));
    ctx.queue.submit([enc.finish()]);
    ctx.wait()
}

pub fn unet_bench(engine: &Engine, a: &UnetBenchArgs) -> Result<UnetBenchReport> {
    use crate::kernels::nn::NnKernels;
    use crate::model::unet::candle::CandleUnet;
    use crate::model::unet::GpuUnet;
    use crate::model::unet::{UnetConfig, Weights};
    if a.size < 8 || a.k.contains(&0) || a.horizon == 0 || a.horizon % 8 != 0 {
        return Err(Error::invalid("bench unet", "need --size >= 8, every --k >= 1 and --horizon a multiple of 8"));
    }
    let against = a.against.as_deref().map(Against::parse).transpose()?;
    let ctx = &engine.ctx;
    let kernels = NnKernels::new(ctx)?;
    let weights = Weights::random(&if a.tiny { UnetConfig::tiny() } else { UnetConfig::default() }, 0)?;
    let reference = CandleUnet::new(&weights)?;
    let belief = synthetic::gaussians(a.size, a.size, 4, 1);
    let bw = belief.weights();
    let mut rows = Vec::new();
    for &k in &a.k {
        let net = GpuUnet::new(ctx, &kernels, &weights, k, a.horizon, a.size, a.size)?;
        let t_first = Instant::now();
        net.set_belief(ctx, &kernels, &bw)?;
        net.set_step(75)?;
        one_step(ctx, &net, &kernels, &[])?;
        let gpu_first_ms = t_first.elapsed().as_secs_f64() * 1e3;
        let gpu_encode_ms = median_ms(
            || {
                net.set_belief(ctx, &kernels, &bw)?;
                ctx.wait()
            },
            a.repeats.min(3),
        )?;
        let step = || one_step(ctx, &net, &kernels, &[]);
        step()?; // warm-up
        let cpu0 = process_cpu_s();
        let gpu_step_ms = median_ms(step, a.repeats)?;
        let gpu_step_cpu_ms = cpu0.zip(process_cpu_s()).map(|(c0, c1)| (c1 - c0) * 1e3 / a.repeats.max(1) as f64);
        let against = match &against {
            Some(choices) => {
                let kb = choices.kernels(engine)?;
                let nb = GpuUnet::new(ctx, &kb, &weights, k, a.horizon, a.size, a.size)?;
                nb.set_belief(ctx, &kb, &bw)?;
                nb.set_step(75)?;
                let step_b = || one_step(ctx, &nb, &kb, &choices.repeat);
                step_b()?; // warm-up
                let (mut ta, mut tb) = (Vec::new(), Vec::new());
                for i in 0..a.repeats.max(1) {
                    // A then B, then B then A, ...
                    for b_side in [i % 2 == 1, i % 2 == 0] {
                        let t0 = Instant::now();
                        if b_side {
                            step_b()?;
                            tb.push(t0.elapsed().as_secs_f64() * 1e3);
                        } else {
                            step()?;
                            ta.push(t0.elapsed().as_secs_f64() * 1e3);
                        }
                    }
                }
                let mut ratios: Vec<f64> = ta.iter().zip(&tb).map(|(x, y)| y / x).collect();
                ratios.sort_by(|x, y| x.total_cmp(y));
                let q = |f: f64| ratios[((ratios.len() - 1) as f64 * f).round() as usize];
                Some(AgainstRow {
                    config: choices.spec.clone(),
                    pairs: ratios.len(),
                    base_step_ms: median(&ta),
                    gpu_step_ms: median(&tb),
                    paired_ratio: median(&ratios),
                    paired_ratio_q1: q(0.25),
                    paired_ratio_q3: q(0.75),
                })
            }
            None => None,
        };
        if a.profile {
            print_profile(&format!("K = {k}"), &net.step, ctx, &kernels)?;
        }
        let enc = reference.encode(&bw, a.size, a.size)?;
        let cpu_encode_ms = median_ms(|| reference.encode(&bw, a.size, a.size).map(|_| ()), a.cpu_repeats.min(2))?;
        let x: Vec<f32> = {
            let mut rng = ChaCha8Rng::seed_from_u64(k as u64);
            (0..k * a.horizon * 4).map(|_| rng.random_range(-1.0f32..1.0)).collect()
        };
        let cpu_step_ms = median_ms(|| reference.step(&x, k, a.horizon, 75.0, &enc).map(|_| ()), a.cpu_repeats)?;
        let flops = net.flops_per_step();
        rows.push(UnetBenchRow {
            k,
            horizon: a.horizon,
            gflop_per_step: flops / 1e9,
            gpu_step_ms,
            gpu_encode_ms,
            gpu_first_ms,
            gpu_gflops: flops / gpu_step_ms / 1e6,
            gpu_step_cpu_ms,
            cpu_step_ms,
            cpu_encode_ms,
            cpu_gflops: flops / cpu_step_ms / 1e6,
            speedup_step: cpu_step_ms / gpu_step_ms,
            against,
        });
    }
    Ok(UnetBenchReport {
        adapter: ctx.adapter_label(),
        gemm_path: format!("{:?}{}", kernels.gemm, if kernels.subgroups { " (subgroups)" } else { "" }),
        cpu_threads: rayon::current_num_threads(),
        size: a.size,
        n_params: weights.n_params(),
        rows,
    })
}

pub fn plan_bench(engine: &Engine, a: &PlanBenchArgs) -> Result<PlanBenchReport> {
    use crate::model::unet::candle::CandleUnet;
    use crate::model::unet::{UnetConfig, Weights};
    use crate::planner::diffusion::sampler::sample_cpu;
    use crate::planner::diffusion::{GpuSampler, SampleOpts, Sampler};
    if a.size < 8 || a.k.contains(&0) || a.horizon.iter().any(|&t| t == 0 || t % 8 != 0) {
        return Err(Error::invalid(
            "bench plan",
            "need --size >= 8, every --k >= 1 and every --horizon a multiple of 8",
        ));
    }
    if a.guidance_every == 0 || a.cpu_steps == 0 {
        return Err(Error::invalid("--guidance-every/--cpu-steps", "must be at least 1"));
    }
    let ctx = &engine.ctx;
    let weights = Weights::random(&if a.tiny { UnetConfig::tiny() } else { UnetConfig::default() }, 0)?;
    let reference = if a.no_cpu { None } else { Some(CandleUnet::new(&weights)?) };
    let belief = synthetic::gaussians(a.size, a.size, 4, 1);
    let sensor = Sensor::default();
    let mut rows = Vec::new();
    let mut gemm_path = String::new();
    for &t in &a.horizon {
        for &k in &a.k {
            let mut sampler = GpuSampler::new(engine, &weights, &belief, k, t, sensor)?;
            gemm_path = sampler.gemm_label();
            let starts = crate::planner::random_starts(a.size, a.size, k, a.seed);
            let flops = sampler.net.flops_per_step();
            for (name, kind) in [("DDPM 150", Sampler::Ddpm), ("DDIM 25", Sampler::Ddim { steps: 25, eta: 0.0 })] {
                let opts = SampleOpts {
                    horizon: t,
                    sampler: kind,
                    guidance_scale: a.guidance_scale,
                    guidance_every: a.guidance_every,
                    smooth_scale: 0.0,
                    guidance_weight: Default::default(),
                    seed: a.seed,
                    sensor,
                };
                let (t0, cpu0) = (Instant::now(), process_cpu_s());
                let (_, timing) = sampler.plan(engine, &belief, &starts, &opts)?;
                let gpu_plan_s = t0.elapsed().as_secs_f64();
                let gpu_plan_cpu_s = cpu0.zip(process_cpu_s()).map(|(c0, c1)| c1 - c0);
                let (cpu_plan_s, extrapolated) = match &reference {
                    None => (None, false),
                    Some(r) => {
                        let (secs, done) = sample_cpu(r, &belief, &starts, &opts, Some(a.cpu_steps))?;
                        let full = timing.steps;
                        (Some(secs * full as f64 / done as f64), done < full)
                    }
                };
                rows.push(PlanBenchRow {
                    k,
                    horizon: t,
                    sampler: name.into(),
                    steps: timing.steps,
                    guided_steps: timing.guided_steps,
                    gpu_plan_s,
                    gpu_plan_cpu_s,
                    gpu_encode_s: timing.encode_s,
                    gpu_gflops: flops * timing.steps as f64 / gpu_plan_s / 1e9,
                    cpu_plan_s,
                    cpu_extrapolated: extrapolated,
                    speedup: cpu_plan_s.map(|c| c / gpu_plan_s),
                });
                tracing::info!(k, t, name, gpu_plan_s, "plan timed");
            }
        }
    }
    Ok(PlanBenchReport {
        adapter: ctx.adapter_label(),
        gemm_path,
        cpu_threads: rayon::current_num_threads(),
        size: a.size,
        guidance_scale: a.guidance_scale,
        guidance_every: a.guidance_every,
        rows,
    })
}

#[derive(Args, Debug, Clone)]
pub struct VisBenchArgs {
    /// Map size (square).
    #[arg(long, default_value_t = 256, value_parser = crate::limits::parse::grid_side)]
    pub size: usize,
    /// Poses per trajectory.
    #[arg(long, default_value_t = 144, value_parser = crate::limits::parse::poses)]
    pub t: usize,
    /// Team sizes to measure.
    #[arg(long, value_delimiter = ',', default_value = "1,5,64", value_parser = crate::limits::parse::team)]
    pub k: Vec<usize>,
    /// Timed GPU repetitions (median reported), spread over the twin's rounds.
    #[arg(long, default_value_t = 10)]
    pub repeats: usize,
    /// Timed CPU twin repetitions (median reported): GPU and twin alternate in this many
    /// rounds, and each speedup is the median of the rounds' ratios.
    #[arg(long, default_value_t = 5)]
    pub cpu_repeats: usize,
    /// Seed: the same seed on the same adapter gives the same output.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print the report as JSON on stdout.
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
    /// CPU time / GPU time: the median over the alternating rounds of each round's ratio.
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
            let mut th: f64 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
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

/// CPU time (user + system, all threads) this process has used so far, in seconds.
#[cfg(unix)]
fn process_cpu_s() -> Option<f64> {
    let mut u = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: getrusage only writes the struct it is given.
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, u.as_mut_ptr()) } != 0 {
        return None;
    }
    // SAFETY: getrusage returned 0, so it filled the struct.
    let u = unsafe { u.assume_init() };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    Some(s(u.ru_utime) + s(u.ru_stime))
}

#[cfg(not(unix))]
fn process_cpu_s() -> Option<f64> {
    None
}

fn median_ms(f: impl FnMut() -> Result<()>, n: usize) -> Result<f64> {
    Ok(median(&times_ms(f, n)?))
}

/// Wall time of each of `n` (at least 1) runs of `f`, in ms.
fn times_ms(mut f: impl FnMut() -> Result<()>, n: usize) -> Result<Vec<f64>> {
    let mut v = Vec::with_capacity(n);
    for _ in 0..n.max(1) {
        let t0 = Instant::now();
        f()?;
        v.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    Ok(v)
}

/// The median (the upper one of an even count) of a non-empty list.
fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

pub fn visibility_bench(engine: &Engine, a: &VisBenchArgs) -> Result<VisBenchReport> {
    if a.size < 16 || a.t == 0 || a.k.contains(&0) {
        return Err(Error::invalid("bench visibility", "need --size >= 16, --t >= 1 and every --k >= 1"));
    }
    let ctx = &engine.ctx;
    let kernels = VisibilityKernels::new(ctx)?;
    let sensor = Sensor::default();
    let belief: BeliefMap = synthetic::gaussians(a.size, a.size, 6, a.seed);
    let bar = crate::progress::bar(a.k.len() as u64, "team sizes");
    let mut rows = Vec::new();
    for &k in &a.k {
        bar.set_message(format!("K = {k}"));
        let trajs = random_walks(a.size, k, a.t, a.seed + k as u64);
        let plan = VisibilityPlan::new(ctx, &kernels, &belief, &vec![a.t; k], sensor, None)?;
        let flat: Vec<Pose> = trajs.iter().flatten().copied().collect();
        plan.set_poses(ctx, &flat)?;
        let fwd = VisRequest::default();
        let grad = VisRequest { gradient: true, ..Default::default() };
        for _ in 0..2 {
            plan.execute(ctx, &kernels, grad)?;
        }
        if a.profile {
            for _ in 0..3 {
                let prof = plan.profile(ctx, &kernels, true)?;
                let line: Vec<String> = prof.iter().map(|(n, t)| format!("{n} {t:.2}ms")).collect();
                eprintln!("K = {k}: {}", line.join(", "));
            }
        }
        // GPU and twin are timed in alternating rounds (GPU runs, then one twin run of each
        // kind), so that a slow phase of a shared machine slows both alike; each speedup is
        // the median over the rounds of the round's twin time over its median GPU time.
        let rounds = a.cpu_repeats.max(1);
        let per_round = a.repeats.max(1).div_ceil(rounds);
        let (mut gf, mut gg, mut cf, mut cg) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut rf, mut rg) = (Vec::new(), Vec::new());
        let mut twin_f = || {
            std::hint::black_box(reference::visibility::forward(&belief, &trajs, &sensor));
            Ok(())
        };
        let mut twin_g = || {
            let f = reference::visibility::forward(&belief, &trajs, &sensor);
            std::hint::black_box(reference::visibility::gradient(&belief, &trajs, &sensor, &f));
            Ok(())
        };
        for _ in 0..rounds {
            // one untimed GPU run first: the twin's run before it has filled the caches
            plan.execute(ctx, &kernels, grad)?;
            let f = times_ms(|| plan.execute(ctx, &kernels, fwd).map(|_| ()), per_round)?;
            let g = times_ms(|| plan.execute(ctx, &kernels, grad).map(|_| ()), per_round)?;
            let c_f = times_ms(&mut twin_f, 1)?[0];
            let c_g = times_ms(&mut twin_g, 1)?[0];
            rf.push(c_f / median(&f));
            rg.push(c_g / median(&g));
            gf.extend(f);
            gg.extend(g);
            cf.push(c_f);
            cg.push(c_g);
        }
        let (g_f, g_g, c_f, c_g) = (median(&gf), median(&gg), median(&cf), median(&cg));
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
            speedup_forward: median(&rf),
            speedup_forward_grad: median(&rg),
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

fn json_out<T: Serialize>(v: &T) -> Result<()> {
    let s = serde_json::to_string_pretty(v).map_err(|e| Error::invalid("json", e.to_string()))?;
    println!("{s}");
    Ok(())
}

pub fn run(gpu: &LazyEngine, cmd: &BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Gemm(a) => {
            let (adapter_label, path, rows) = gemm_bench(&*gpu.get()?, a)?;
            if a.json {
                return json_out(
                    &serde_json::json!({"adapter": adapter_label, "gemm_path": path, "cpu_threads": rayon::current_num_threads(), "repeats": a.repeats, "rows": rows}),
                );
            }
            println!(
                "adapter {adapter_label} ({path} GEMM), candle on {} CPU threads, best of {} runs each",
                rayon::current_num_threads(),
                a.repeats
            );
            println!("| rows x in x out | GFLOP | GPU | GPU GFLOP/s | candle | candle GFLOP/s | candle/GPU | max rel. diff |");
            println!("|---|---:|---:|---:|---:|---:|---:|---:|");
            for r in &rows {
                println!(
                    "| {} x {} x {} | {:.3} | {:.2} ms | {:.1} | {:.2} ms | {:.1} | {:.2}x | {:.1e} |",
                    r.rows,
                    r.inputs,
                    r.outputs,
                    r.gflop,
                    r.gpu_ms,
                    r.gpu_gflops,
                    r.cpu_ms,
                    r.cpu_gflops,
                    r.ratio,
                    r.max_rel_diff
                );
            }
            Ok(())
        }
        BenchCommand::TrainClip(a) => {
            let r = train_clip_bench(a)?;
            if a.json {
                return json_out(&r);
            }
            println!(
                "{} on {} threads, {} parameters ({:?}), batch {}, median of {} steps",
                r.device, r.cpu_threads, r.n_params, r.size, r.batch, a.steps
            );
            println!("| step | per pair | image forward per window |");
            println!("|---:|---:|---:|");
            println!("| {:.0} ms | {:.2} ms | {:.3} ms |", r.step_ms, r.ms_per_pair, r.image_forward_ms_per_window);
            Ok(())
        }
        BenchCommand::Train(a) => {
            let r = train_bench(a)?;
            if a.json {
                return json_out(&r);
            }
            println!(
                "{} on {} threads, {} parameters, batch {}, T = {}, beliefs {}^2, median of {} steps",
                r.device, r.cpu_threads, r.n_params, r.batch, r.horizon, r.size, a.steps
            );
            println!("| step | per sample | samples/s | loss |");
            println!("|---:|---:|---:|---:|");
            println!(
                "| {:.0} ms | {:.1} ms | {:.2} | {:.4} |",
                r.step_ms, r.ms_per_sample, r.samples_per_s, r.final_loss
            );
            if let (Some(s), Some(x)) = (r.stock_step_ms, r.fused_speedup) {
                println!(
                    "candle's stock ops: {s:.0} ms a step, {:.1} ms a sample; the fused ops are {x:.2}x faster",
                    s / r.batch as f64
                );
            }
            Ok(())
        }
        BenchCommand::World(a) => {
            let rows = world_bench(a)?;
            if a.json {
                return json_out(&serde_json::json!({"size_m": a.size_m, "gsd": a.gsd, "seed": a.seed, "rows": rows}));
            }
            println!(
                "world {} m at {} m/px, seed {}, median of {} runs, CPU (no GPU used)",
                a.size_m, a.gsd, a.seed, a.repeat
            );
            println!("| style | pixels | buildings | generate, {} threads | generate, 1 thread | 1 thread / all | encode PNG+JSON | total | Mpx/s | same bytes |", rows.first().map_or(0, |r| r.threads));
            println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|");
            for r in &rows {
                println!(
                    "| {} | {} | {} | {:.0} ms | {:.0} ms | {:.2}x | {:.0} ms | {:.0} ms | {:.1} | {} |",
                    r.style,
                    r.pixels,
                    r.buildings,
                    r.generate_ms,
                    r.generate_1thread_ms,
                    r.speedup,
                    r.encode_ms,
                    r.generate_ms + r.encode_ms,
                    r.mpx_per_s,
                    r.identical
                );
            }
            Ok(())
        }
        BenchCommand::Sim(a) => {
            let (adapter_label, rows) = sim_bench(&*gpu.get()?, a)?;
            if a.json {
                return json_out(
                    &serde_json::json!({"adapter": adapter_label, "seconds": a.seconds, "dt": a.dt, "rows": rows}),
                );
            }
            println!(
                "adapter {adapter_label}, {} CPU threads, {} s at dt {} ({} Hz), {} RK4 steps a dispatch",
                rayon::current_num_threads(),
                a.seconds,
                a.dt,
                (1.0 / a.dt).round(),
                a.substeps
            );
            println!("| drones | GPU wall | GPU drone-steps/s | real-time factor | CPU 1 thread | CPU all threads | GPU / CPU all |");
            println!("|---:|---:|---:|---:|---:|---:|---:|");
            for r in &rows {
                println!(
                    "| {} | {:.2} s | {:.3e} | {:.1}x | {:.3e} | {:.3e} | {:.2}x |",
                    r.drones,
                    r.gpu_s,
                    r.gpu_drone_steps_per_s,
                    r.gpu_realtime_factor,
                    r.cpu1_drone_steps_per_s,
                    r.cpun_drone_steps_per_s,
                    r.speedup
                );
            }
            Ok(())
        }
        BenchCommand::Clip(a) => {
            let r = clip_bench(&*gpu.get()?, a)?;
            if a.json {
                return json_out(&r);
            }
            let what = match r.model {
                ClipBenchModel::VitB32 => "ViT-B/32-size CLIP (random weights)",
                ClipBenchModel::Shipped => "the shipped CLIP (weights/clip-aerial)",
            };
            println!(
                "adapter {} ({} GEMM), {} CPU threads, {what}, {} parameters",
                r.adapter, r.gemm_path, r.cpu_threads, r.n_params
            );
            println!("| part | GPU | candle | candle/GPU |");
            println!("|---|---:|---:|---:|");
            println!(
                "| vision tower, {} crops of {} | {:.0} ms ({:.1} crops/s) | {:.0} ms ({:.1} crops/s) | {:.2}x |",
                r.batch,
                r.image_size,
                r.gpu_vision_ms,
                r.gpu_crops_per_s,
                r.cpu_vision_ms,
                r.cpu_crops_per_s,
                r.cpu_vision_ms / r.gpu_vision_ms
            );
            println!(
                "| text tower, 4 prompts | {:.0} ms | {:.0} ms | {:.2}x |",
                r.gpu_text_ms,
                r.cpu_text_ms,
                r.cpu_text_ms / r.gpu_text_ms
            );
            println!(
                "| vision tower activations and scratch, {} crops | {:.1} MiB | - | - |",
                r.batch,
                r.vision_scratch_bytes as f64 / (1 << 20) as f64
            );
            println!(
                "| vision tower with the dense head, {} crops | {:.0} ms ({:.2}x the plain tower) | - | - |",
                r.batch,
                r.gpu_vision_dense_ms,
                r.gpu_vision_dense_ms / r.gpu_vision_ms
            );
            for (what, s, t) in [
                ("the paper's 224 px windows", r.gpu_belief_s, &r.belief_timings),
                ("belief's defaults (112 px windows, dense 0.5)", r.default_belief_s, &r.default_belief_timings),
            ] {
                if let (Some(s), Some(t)) = (s, t) {
                    println!(
                        "| belief map of a {0} x {0} image, {what}, {1} windows: text {2:.2} s, windows {3:.2} s, post-processing {4:.2} s | {s:.1} s | - | - |",
                        r.belief_image, t.windows, t.text_s, t.windows_s, t.post_s
                    );
                }
            }
            Ok(())
        }
        BenchCommand::Unet(a) => {
            let r = unet_bench(&*gpu.get()?, a)?;
            if a.json {
                return json_out(&r);
            }
            println!(
                "adapter {} ({} GEMM), {} CPU threads, {} parameters, belief {}^2",
                r.adapter, r.gemm_path, r.cpu_threads, r.n_params, r.size
            );
            println!("| K | T | GFLOP/step | GPU step | GPU GFLOP/s | GPU step CPU time | GPU encoders | candle step | candle GFLOP/s | candle encoders | candle/GPU |");
            println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
            for w in &r.rows {
                let cpu = w.gpu_step_cpu_ms.map_or("-".into(), |c| format!("{c:.1} ms"));
                println!(
                    "| {} | {} | {:.2} | {:.1} ms | {:.1} | {cpu} | {:.1} ms | {:.1} ms | {:.1} | {:.1} ms | {:.2}x |",
                    w.k,
                    w.horizon,
                    w.gflop_per_step,
                    w.gpu_step_ms,
                    w.gpu_gflops,
                    w.gpu_encode_ms,
                    w.cpu_step_ms,
                    w.cpu_gflops,
                    w.cpu_encode_ms,
                    w.speedup_step
                );
            }
            if let Some(w) = r.rows.first() {
                println!(
                    "first encoding + step (K = {}; on llvmpipe it compiles what Mesa's shader cache lacks): {:.1} ms",
                    w.k, w.gpu_first_ms
                );
            }
            for (w, b) in r.rows.iter().filter_map(|w| w.against.as_ref().map(|b| (w, b))) {
                println!(
                    "K = {}, against {}: {:.1} ms a step against {:.1} ms, paired ratio {:.3} (quartiles {:.3}-{:.3}, {} pairs)",
                    w.k, b.config, b.gpu_step_ms, b.base_step_ms, b.paired_ratio, b.paired_ratio_q1, b.paired_ratio_q3, b.pairs
                );
            }
            Ok(())
        }
        BenchCommand::Plan(a) => {
            let r = plan_bench(&*gpu.get()?, a)?;
            if a.json {
                return json_out(&r);
            }
            println!(
                "adapter {} ({} GEMM), {} CPU threads, belief {}^2, guidance scale {} every {} steps",
                r.adapter, r.gemm_path, r.cpu_threads, r.size, r.guidance_scale, r.guidance_every
            );
            println!("| K | T | sampler | steps (guided) | GPU plan | GPU plan CPU time | GPU GFLOP/s | candle plan | candle/GPU |");
            println!("|---:|---:|---|---:|---:|---:|---:|---:|---:|");
            for w in &r.rows {
                let cpu = w
                    .cpu_plan_s
                    .map_or("-".into(), |c| format!("{c:.1} s{}", if w.cpu_extrapolated { "*" } else { "" }));
                let sp = w.speedup.map_or("-".into(), |s| format!("{s:.2}x"));
                let pc = w.gpu_plan_cpu_s.map_or("-".into(), |c| format!("{c:.2} s"));
                println!(
                    "| {} | {} | {} | {} ({}) | {:.2} s | {pc} | {:.1} | {cpu} | {sp} |",
                    w.k, w.horizon, w.sampler, w.steps, w.guided_steps, w.gpu_plan_s, w.gpu_gflops
                );
            }
            if r.rows.iter().any(|w| w.cpu_extrapolated) {
                println!("* measured over the first --cpu-steps steps, scaled to the full step count");
            }
            Ok(())
        }
        BenchCommand::Visibility(a) => {
            let r = visibility_bench(&*gpu.get()?, a)?;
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
