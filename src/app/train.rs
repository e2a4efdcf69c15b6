//! `train`: the diffusion network trained on expert data, with checkpoints that a killed run
//! resumes from, validation plans at intervals, a loss plot and the shipped EMA weights.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::gpu::Engine;
use crate::map::BeliefMap;
use crate::model::unet::{UnetConfig, Weights};
use crate::planner::diffusion::{DiffusionPlanner, SampleOpts, Sampler};
use crate::planner::TeamPlanner;
use crate::train::{checkpoint, Batch, Dataset, Losses, TrainOpts, Trainer};

/// What one `train` run does.
#[derive(Debug, Clone)]
pub struct TrainSpec {
    pub datasets: Vec<PathBuf>,
    pub val: Option<PathBuf>,
    pub out: PathBuf,
    pub config: UnetConfig,
    pub opts: TrainOpts,
    /// Total optimiser steps of the run (a resumed run continues up to it).
    pub steps: u64,
    pub batch: usize,
    pub resume: Option<PathBuf>,
    /// Weights to start from instead of a random network (fine-tuning).
    pub init: Option<PathBuf>,
    /// Where checkpoints go (`OUT.ckpt` unless given).
    pub checkpoint: PathBuf,
    pub checkpoint_every_s: f64,
    /// Validate every this many steps (and at the end); 0: only at the end.
    pub val_every: u64,
    /// Held-out maps scored at each validation.
    pub val_maps: usize,
    pub augment: bool,
}

/// One validation: mean normalised detection and path length of unguided plans (K = 1) of
/// the EMA network on held-out maps, and of the guided plans.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Validation {
    pub step: u64,
    pub detection: f64,
    pub path_length: f64,
    pub guided_detection: f64,
    pub guided_path_length: f64,
    /// How much the network's noise prediction depends on the belief
    /// ([`belief_sensitivity`]); 0 in histories written before it existed.
    #[serde(default)]
    pub belief_sensitivity: f64,
}

/// The run's record (kept in the checkpoint so a resumed run continues it).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct History {
    /// Mean losses over each logging window.
    pub losses: Vec<Losses>,
    pub validations: Vec<Validation>,
    /// Training wall time so far over all sessions, s.
    pub wall_s: f64,
    pub samples: usize,
    pub datasets: Vec<String>,
    pub batch: usize,
}

#[derive(Debug, Serialize)]
pub struct TrainReport {
    pub out: String,
    pub checkpoint: String,
    pub plot: String,
    pub steps: u64,
    pub resumed_from: Option<u64>,
    pub samples: usize,
    pub n_params: usize,
    pub wall_s: f64,
    pub samples_per_s: f64,
    pub final_losses: Option<Losses>,
    pub validation: Option<Validation>,
    pub config: UnetConfig,
}

/// The validation sampler: DDIM, 30 steps, unguided (the network alone) and gently guided
/// (var weighting, scale 0.5: the authors' weighting, `plan`'s default with DDPM, makes DDIM's
/// 30 steps jitter into paths of some 18,000 px).
fn val_opts(horizon: usize, guided: bool, sensor: crate::sensor::Sensor) -> SampleOpts {
    SampleOpts {
        horizon,
        sampler: Sampler::Ddim { steps: 30, eta: 0.0 },
        guidance_scale: if guided { 0.5 } else { 0.0 },
        guidance_weight: crate::planner::diffusion::GuidanceWeight::Var,
        guidance_every: 3,
        seed: 0,
        sensor,
        ..SampleOpts::default()
    }
}

/// Mean normalised detection and path length of K = 1 plans on `maps` (seeded starts as the
/// benchmark draws them).
pub fn validate(engine: &Arc<Engine>, w: &Weights, maps: &[BeliefMap], opts: &SampleOpts) -> Result<(f64, f64)> {
    let planner = DiffusionPlanner::new(engine.clone(), w.clone(), opts.clone(), None);
    let (mut det, mut len) = (0.0, 0.0);
    for (i, b) in maps.iter().enumerate() {
        let seed = crate::seeds::map_seed(7, i);
        let starts = crate::planner::random_starts(b.height, b.width, 1, seed);
        let set = planner.plan(b, &starts, seed)?;
        let trajs: Vec<Vec<_>> = set.trajectories.iter().map(|t| t.poses.clone()).collect();
        det += crate::reference::visibility::objective(b, &trajs, &opts.sensor);
        len += set.trajectories.iter().map(|t| t.path_length()).sum::<f64>();
    }
    Ok((det / maps.len() as f64, len / maps.len() as f64))
}

/// How much the network's prediction depends on the belief: for one seeded noisy sample at
/// a noisy step (10 below the last), max |eps(map a) - eps(map b)| / max |eps(map a)| over
/// consecutive pairs of `maps` (same size), averaged. 0 for a network that ignores the
/// belief (the first trained networks were at about 5e-4). Candle on the CPU.
pub fn belief_sensitivity(w: &Weights, maps: &[BeliefMap], seed: u64) -> Result<f64> {
    if maps.len() < 2 {
        return Ok(0.0);
    }
    let net = crate::model::unet::candle::CandleUnet::new(w)?;
    let t = w.config.horizon;
    let s = crate::seeds::seed32(seed);
    let x: Vec<f32> = (0..t * w.config.transition_dim)
        .map(|i| crate::planner::diffusion::sampler::gauss(s, 0, i as u32) as f32)
        .collect();
    let k = w.config.n_timesteps.saturating_sub(10) as f32;
    let eps: Vec<Vec<f32>> =
        maps.iter().map(|m| net.forward(&x, 1, t, k, &m.weights(), m.height, m.width)).collect::<Result<_>>()?;
    let mut sum = 0.0;
    for p in eps.windows(2) {
        let gap = p[0].iter().zip(&p[1]).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        let size = p[0].iter().fold(0f32, |m, a| m.max(a.abs()));
        sum += gap as f64 / (size as f64).max(1e-12);
    }
    Ok(sum / (eps.len() - 1) as f64)
}

fn val_maps(dir: &Path, n: usize) -> Result<Vec<BeliefMap>> {
    let refs = crate::eval::benchmark::read_manifests(dir)?;
    refs.iter().take(n).map(|r| BeliefMap::load(&r.path)).collect()
}

/// The loss and validation curves as one PNG.
pub fn plot(h: &History, path: &Path) -> Result<()> {
    let mut series = vec![
        ("diffusion".to_string(), h.losses.iter().map(|l| (l.step as f64, l.diffusion)).collect::<Vec<_>>()),
        ("1 - J".to_string(), h.losses.iter().map(|l| (l.step as f64, l.coverage)).collect()),
        ("total / 3".to_string(), h.losses.iter().map(|l| (l.step as f64, l.total / 3.0)).collect()),
    ];
    series.push(("val det.".into(), h.validations.iter().map(|v| (v.step as f64, v.detection)).collect()));
    series
        .push(("val det. guided".into(), h.validations.iter().map(|v| (v.step as f64, v.guided_detection)).collect()));
    crate::eval::plot::save_curves("Planner training: losses and validation detection", series, path)
}

/// Mean of a window of losses.
fn mean(ls: &[Losses]) -> Losses {
    let n = ls.len().max(1) as f64;
    let s = |f: &dyn Fn(&Losses) -> f64| ls.iter().map(f).sum::<f64>() / n;
    Losses {
        step: ls.last().map_or(0, |l| l.step),
        diffusion: s(&|l| l.diffusion),
        coverage: s(&|l| l.coverage),
        smooth: s(&|l| l.smooth),
        total: s(&|l| l.total),
        grad_norm: s(&|l| l.grad_norm),
    }
}

/// Runs (or resumes) the training of `spec`; `engine` runs validation plans (none: no
/// validation). Writes the EMA weights to `spec.out` (f16), the checkpoint and a plot
/// `OUT.png`, all atomically.
pub fn train(spec: &TrainSpec, engine: Option<Arc<Engine>>) -> Result<TrainReport> {
    if spec.batch == 0 {
        return Err(Error::invalid("batch", "must be at least 1"));
    }
    if spec.steps == 0 {
        return Err(Error::invalid("steps", "must be at least 1"));
    }
    if spec.checkpoint_every_s.is_nan() || spec.checkpoint_every_s <= 0.0 {
        return Err(Error::invalid("checkpoint_every", "must be a positive number of seconds"));
    }
    spec.opts.validate()?;
    crate::train::keep_freed_memory();
    let dev = candle_core::Device::Cpu;
    let (mut tr, mut hist, resumed_from) = match &spec.resume {
        Some(ck) => {
            let file = ck.display().to_string();
            let bytes = std::fs::read(ck).map_err(|e| Error::io(ck, e))?;
            let h = checkpoint::header(&bytes, &file)?;
            let w = Weights::random(&h.config, h.opts.seed)?;
            let mut tr = Trainer::new(&w, h.opts.clone(), &dev)?;
            let h = checkpoint::load_into(&mut tr, ck)?;
            let hist: History = serde_json::from_value(h.run.clone())
                .map_err(|e| Error::format(&file, format!("checkpoint history: {e}")))?;
            tracing::info!(step = h.step, checkpoint = %file, "resuming");
            (tr, hist, Some(h.step))
        }
        None => {
            let w = match &spec.init {
                Some(path) => {
                    let w = Weights::load(path)?;
                    if w.config != spec.config {
                        return Err(Error::invalid(
                            "--init",
                            format!(
                                "{}: its network config differs from the one asked for ({:?} against {:?})",
                                path.display(),
                                w.config,
                                spec.config
                            ),
                        ));
                    }
                    tracing::info!(weights = %path.display(), "starting from given weights");
                    w
                }
                None => Weights::random(&spec.config, spec.opts.seed)?,
            };
            (Trainer::new(&w, spec.opts.clone(), &dev)?, History::default(), None)
        }
    };
    let horizon = tr.config.horizon;
    let t_load = Instant::now();
    let data = Dataset::load(&spec.datasets, horizon)?;
    data.check_sizes()?;
    tracing::info!(samples = data.len(), seconds = t_load.elapsed().as_secs_f64(), "training data loaded");
    hist.samples = data.len();
    hist.batch = spec.batch;
    hist.datasets = spec.datasets.iter().map(|d| d.display().to_string()).collect();
    let val = match (&spec.val, &engine) {
        (Some(dir), Some(_)) => val_maps(dir, spec.val_maps)?,
        (Some(_), None) => return Err(Error::NoAdapter),
        _ => Vec::new(),
    };
    let bar = crate::progress::bar(spec.steps, "steps");
    bar.set_position(tr.step);
    let run_t0 = Instant::now();
    let wall_before = hist.wall_s;
    let mut last_ckpt = Instant::now();
    let mut window = Vec::new();
    let log_every = 10u64;
    let seed = tr.opts.seed;
    let start_step = tr.step;
    let save = |tr: &Trainer, hist: &mut History| -> Result<()> {
        hist.wall_s = wall_before + run_t0.elapsed().as_secs_f64();
        checkpoint::save(tr, &serde_json::to_value(&*hist).expect("history serialises"), &spec.checkpoint)
    };
    let do_val = |tr: &Trainer| -> Result<Option<Validation>> {
        let Some(e) = &engine else { return Ok(None) };
        if val.is_empty() {
            return Ok(None);
        }
        let w = tr.weights(true)?;
        let (d, l) = validate(e, &w, &val, &val_opts(horizon, false, tr.opts.sensor))?;
        let (gd, gl) = validate(e, &w, &val, &val_opts(horizon, true, tr.opts.sensor))?;
        let sens = belief_sensitivity(&w, &val[..val.len().min(4)], 11)?;
        Ok(Some(Validation {
            step: tr.step,
            detection: d,
            path_length: l,
            guided_detection: gd,
            guided_path_length: gl,
            belief_sensitivity: sens,
        }))
    };
    while tr.step < spec.steps {
        let t0 = Instant::now();
        let batch =
            Batch::from_host(&tr.config, data.batch(&tr.config, spec.batch, seed, tr.step, spec.augment), &dev)?;
        let l = tr.step(&batch)?;
        window.push(l);
        let rate = spec.batch as f64 / t0.elapsed().as_secs_f64();
        bar.set_position(tr.step);
        bar.set_message(format!(
            "loss {:.3} (diff {:.4}, 1-J {:.3}) {rate:.1} samples/s",
            l.total, l.diffusion, l.coverage
        ));
        if tr.step % log_every == 0 || tr.step == spec.steps {
            let m = mean(&window);
            window.clear();
            if m.step % 100 == 0 {
                tracing::info!(
                    step = m.step,
                    total = m.total,
                    diffusion = m.diffusion,
                    coverage = m.coverage,
                    samples_per_s = rate,
                    "loss"
                );
            }
            hist.losses.push(m);
        }
        if spec.val_every > 0 && tr.step % spec.val_every == 0 && tr.step < spec.steps {
            if let Some(v) = do_val(&tr)? {
                tracing::info!(
                    step = v.step,
                    detection = v.detection,
                    guided = v.guided_detection,
                    belief_sensitivity = v.belief_sensitivity,
                    "validation"
                );
                hist.validations.push(v);
            }
        }
        if last_ckpt.elapsed().as_secs_f64() >= spec.checkpoint_every_s {
            save(&tr, &mut hist)?;
            last_ckpt = Instant::now();
        }
    }
    bar.finish_and_clear();
    if hist.validations.last().is_none_or(|v| v.step != tr.step) {
        if let Some(v) = do_val(&tr)? {
            hist.validations.push(v);
        }
    }
    save(&tr, &mut hist)?;
    let w = tr.weights(true)?;
    let bytes = w.to_bytes(true)?;
    crate::io::atomic_write(&spec.out, |f| f.write_all(&bytes))?;
    let plot_path = spec.out.with_extension("png");
    plot(&hist, &plot_path)?;
    let ran = tr.step - start_step;
    let secs = run_t0.elapsed().as_secs_f64();
    Ok(TrainReport {
        out: spec.out.display().to_string(),
        checkpoint: spec.checkpoint.display().to_string(),
        plot: plot_path.display().to_string(),
        steps: tr.step,
        resumed_from,
        samples: data.len(),
        n_params: w.n_params(),
        wall_s: hist.wall_s,
        samples_per_s: if secs > 0.0 { ran as f64 * spec.batch as f64 / secs } else { 0.0 },
        final_losses: hist.losses.last().copied(),
        validation: hist.validations.last().copied(),
        config: tr.config.clone(),
    })
}
