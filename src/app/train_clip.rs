//! `train-clip`: the project's CLIP trained on `clip-dataset` windows (issue 25), with the
//! planner trainer's machinery (optimiser, atomic checkpoints that `--resume` continues,
//! progress bar, plot), a held-out window evaluation at intervals, and at the end the
//! belief-map scores on held-out towns; and `eval-clip`, those belief-map scores alone.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::belief::openvocab::{generate, BeliefParams};
use crate::error::{Error, Result};
use crate::gpu::Engine;
use crate::model::clip::{ClipTokenizer, ClipWeights, GpuClip};
use crate::train::checkpoint::{field, json, read_meta, tensor_source, write_state};
use crate::train::clip::{evaluate, ClipBatch, ClipData, ClipSize, ClipTrainer, WindowEval};
use crate::train::optim::OptimSettings;
use crate::world::{Style, WorldSpec};

const KIND: &str = "diffippo-gpu CLIP training checkpoint";

pub struct TrainClipSpec {
    pub data: PathBuf,
    pub val: Option<PathBuf>,
    /// The model directory written at the end (config.json, model.safetensors in f16,
    /// tokenizer.json, training.json, training.png).
    pub out: PathBuf,
    pub checkpoint: PathBuf,
    pub resume: Option<PathBuf>,
    pub run: ClipRun,
    pub steps: u64,
    pub val_every: u64,
    pub val_windows: usize,
    pub checkpoint_every_s: f64,
    /// Held-out towns the finished model makes belief maps of (0: none).
    pub eval_towns: usize,
}

/// What a run is fixed to at its start (a resumed run takes it from the checkpoint).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClipRun {
    pub size: ClipSize,
    pub settings: OptimSettings,
    pub batch: usize,
    pub seed: u64,
    pub fire_share: f64,
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct ClipLossPoint {
    pub step: u64,
    pub loss: f64,
    pub grad_norm: f64,
    /// Share of the batch's off-diagonal pairs that are positives.
    pub off_diagonal_positives: f64,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ClipHistory {
    pub losses: Vec<ClipLossPoint>,
    pub validations: Vec<WindowEval>,
    pub wall_s: f64,
    pub data: String,
    pub windows: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrainClipReport {
    pub out: String,
    pub checkpoint: String,
    pub steps: u64,
    pub resumed_from: Option<u64>,
    pub run: ClipRun,
    pub n_params: usize,
    pub windows: usize,
    pub wall_s: f64,
    pub pairs_per_s: f64,
    pub final_loss: Option<f64>,
    pub validation: Option<WindowEval>,
    pub belief: Option<BeliefEval>,
}

fn checkpoint_meta(tr: &ClipTrainer, run: &ClipRun, vocab: usize, hist: &ClipHistory) -> HashMap<String, String> {
    [
        ("kind".to_string(), KIND.to_string()),
        ("run".into(), json(run)),
        ("vocab".into(), vocab.to_string()),
        ("step".into(), tr.step.to_string()),
        ("history".into(), json(hist)),
    ]
    .into()
}

/// The loss and held-out curves as one PNG.
pub fn plot(h: &ClipHistory, path: &Path) -> Result<()> {
    let series = vec![
        ("SigLIP loss / 10".to_string(), h.losses.iter().map(|l| (l.step as f64, l.loss / 10.0)).collect::<Vec<_>>()),
        ("val top-1".into(), h.validations.iter().map(|v| (v.step as f64, v.top1)).collect()),
        ("val concept AUC".into(), h.validations.iter().map(|v| (v.step as f64, v.mean_concept_auc)).collect()),
        ("val fire AUC".into(), h.validations.iter().map(|v| (v.step as f64, v.fire_auc)).collect()),
    ];
    crate::eval::plot::save_curves("CLIP training: loss and held-out windows", series, path)
}

/// Writes the files of a model directory into a fresh sibling of `out` and renames it over
/// `out` (which, if it exists, must be a model directory or empty), so the model appears
/// whole or not at all.
fn write_model_dir(out: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    if out.exists() {
        let is_model = out.join("config.json").exists();
        let empty = std::fs::read_dir(out).map_err(|e| Error::io(out, e))?.next().is_none();
        if !out.is_dir() || !(is_model || empty) {
            return Err(Error::invalid(
                "out",
                format!("{} exists and is not a model directory; give a new or empty one", out.display()),
            ));
        }
    }
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    let tmp = crate::io::temporary_dir_in(parent)?;
    let res = (|| {
        write(&tmp)?;
        if out.exists() {
            std::fs::remove_dir_all(out).map_err(|e| Error::io(out, e))?;
        }
        std::fs::rename(&tmp, out).map_err(|e| Error::io(out, e))
    })();
    if res.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    crate::io::release(&tmp);
    res
}

/// Runs (or resumes) a CLIP training; `engine` (if any) scores the finished model's belief
/// maps on held-out towns.
pub fn train_clip(spec: &TrainClipSpec, engine: Option<&Engine>) -> Result<TrainClipReport> {
    if spec.steps == 0 {
        return Err(Error::invalid("steps", "must be at least 1"));
    }
    if spec.checkpoint_every_s.is_nan() || spec.checkpoint_every_s <= 0.0 {
        return Err(Error::invalid("checkpoint_every", "must be a positive number of seconds"));
    }
    if let Some(dir) = spec.checkpoint.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    crate::train::keep_freed_memory();
    let tok_path = spec.data.join("tokenizer.json");
    let t_load = Instant::now();
    let data = ClipData::load(&spec.data)?;
    tracing::info!(
        windows = data.samples.len(),
        fire_windows = data.fire.len(),
        seconds = t_load.elapsed().as_secs_f64(),
        "training windows loaded"
    );
    let dev = candle_core::Device::Cpu;
    let (mut tr, run, mut hist, resumed_from, vocab) = match &spec.resume {
        Some(ck) => {
            let file = ck.display().to_string();
            let bytes = std::fs::read(ck).map_err(|e| Error::io(ck, e))?;
            let meta = read_meta(&bytes, &file, KIND)?;
            let run: ClipRun = field(&meta, "run", &file)?;
            let vocab: usize = field(&meta, "vocab", &file)?;
            let step: u64 = field(&meta, "step", &file)?;
            let hist: ClipHistory = field(&meta, "history", &file)?;
            let mut tr =
                ClipTrainer::new(&ClipWeights::random(run.size.config(vocab)?, run.seed)?, run.settings, true)?;
            tr.opt.restore(tensor_source(&bytes, &file, &dev)?)?;
            tr.step = step;
            tracing::info!(step, checkpoint = %file, "resuming");
            (tr, run, hist, Some(step), vocab)
        }
        None => {
            let run = spec.run;
            if run.batch < 2 {
                return Err(Error::invalid("batch", "must be at least 2 (a contrastive loss needs pairs)"));
            }
            if !(0.0..=1.0).contains(&run.fire_share) {
                return Err(Error::invalid("fire_share", format!("{} is not in [0, 1]", run.fire_share)));
            }
            if run.size.res != data.params.res {
                return Err(Error::invalid(
                    "res",
                    format!(
                        "the windows of {} are {} px; the model's input must match",
                        spec.data.display(),
                        data.params.res
                    ),
                ));
            }
            let probe = ClipTokenizer::load(&tok_path, run.size.context)?;
            let vocab = probe.inner().get_vocab_size(true);
            let w = ClipWeights::random(run.size.config(vocab)?, run.seed)?;
            (ClipTrainer::new(&w, run.settings, true)?, run, ClipHistory::default(), None, vocab)
        }
    };
    let tok = ClipTokenizer::load(&tok_path, run.size.context)?;
    if tok.inner().get_vocab_size(true) != vocab {
        return Err(Error::format(
            &tok_path,
            format!("{} tokens, the checkpoint's model has {vocab}", tok.inner().get_vocab_size(true)),
        ));
    }
    hist.data = spec.data.display().to_string();
    hist.windows = data.samples.len();
    let val = match &spec.val {
        Some(dir) => Some(ClipData::load(dir)?),
        None => None,
    };
    let bar = crate::progress::bar(spec.steps, "steps");
    bar.set_position(tr.step);
    let run_t0 = Instant::now();
    let wall_before = hist.wall_s;
    let mut last_ckpt = Instant::now();
    let start_step = tr.step;
    let save = |tr: &ClipTrainer, hist: &mut ClipHistory| -> Result<()> {
        hist.wall_s = wall_before + run_t0.elapsed().as_secs_f64();
        write_state(tr.opt.state_tensors(), checkpoint_meta(tr, &run, vocab, hist), &spec.checkpoint)
    };
    let do_val = |tr: &ClipTrainer| -> Result<Option<WindowEval>> {
        let Some(v) = &val else { return Ok(None) };
        let mut e = evaluate(&tr.ema_model()?, &tok, v, spec.val_windows)?;
        e.step = tr.step;
        Ok(Some(e))
    };
    let (mut sum, mut count) = (ClipLossPoint::default(), 0);
    while tr.step < spec.steps {
        let t0 = Instant::now();
        let batch = ClipBatch::draw(&data, &tok, run.batch, run.seed, tr.step, run.fire_share)?;
        let (loss, norm) = tr.step(&batch)?;
        if !loss.is_finite() {
            return Err(Error::invalid("training", format!("the loss is {loss} at step {}; lower --lr", tr.step)));
        }
        sum.loss += loss;
        sum.grad_norm += norm;
        sum.off_diagonal_positives += batch.off_diagonal_positives;
        count += 1;
        let rate = run.batch as f64 / t0.elapsed().as_secs_f64();
        bar.set_position(tr.step);
        bar.set_message(format!("loss {loss:.3} {rate:.0} pairs/s"));
        if tr.step % 10 == 0 || tr.step == spec.steps {
            let c = count as f64;
            let m = ClipLossPoint {
                step: tr.step,
                loss: sum.loss / c,
                grad_norm: sum.grad_norm / c,
                off_diagonal_positives: sum.off_diagonal_positives / c,
            };
            if m.step % 50 == 0 {
                tracing::info!(step = m.step, loss = m.loss, grad_norm = m.grad_norm, pairs_per_s = rate, "loss");
            }
            hist.losses.push(m);
            sum = ClipLossPoint::default();
            count = 0;
        }
        if spec.val_every > 0 && tr.step % spec.val_every == 0 && tr.step < spec.steps {
            if let Some(v) = do_val(&tr)? {
                tracing::info!(
                    step = v.step,
                    top1 = v.top1,
                    concept_auc = v.mean_concept_auc,
                    fire_auc = v.fire_auc,
                    house_on_fire_auc = v.house_on_fire_auc,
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
    let weights = tr.weights(true)?;
    let n_params = weights.tensors.values().map(|t| t.data.len()).sum();
    let belief = match (engine, spec.eval_towns) {
        (_, 0) => None,
        (Some(e), n) => {
            Some(belief_eval(e, &weights, &tok, &held_out_towns(n), &default_queries(), &BeliefParams::default())?)
        }
        (None, _) => {
            tracing::warn!("no GPU adapter: the belief maps of held-out towns are not scored");
            None
        }
    };
    let ran = tr.step - start_step;
    let secs = run_t0.elapsed().as_secs_f64();
    let report = TrainClipReport {
        out: spec.out.display().to_string(),
        checkpoint: spec.checkpoint.display().to_string(),
        steps: tr.step,
        resumed_from,
        run,
        n_params,
        windows: data.samples.len(),
        wall_s: hist.wall_s,
        pairs_per_s: if secs > 0.0 { ran as f64 * run.batch as f64 / secs } else { 0.0 },
        final_loss: hist.losses.last().map(|l| l.loss),
        validation: hist.validations.last().copied(),
        belief: belief.clone(),
    };
    write_model_dir(&spec.out, |dir| {
        weights.save_as(dir, &run.size.config_json(vocab), true)?;
        std::fs::copy(&tok_path, dir.join("tokenizer.json")).map_err(|e| Error::io(&tok_path, e))?;
        let text = serde_json::to_string_pretty(&serde_json::json!({ "report": &report, "history": &hist }))
            .map_err(|e| Error::invalid("json", e.to_string()))?;
        std::fs::write(dir.join("training.json"), text).map_err(|e| Error::io(dir, e))?;
        plot(&hist, &dir.join("training.png"))
    })?;
    Ok(report)
}

/// A query and what its belief map should find.
#[derive(Debug, Clone, Serialize)]
pub struct QueryTarget {
    pub query: String,
    /// "fire" (the burning buildings' footprints) or a class name of the world's classes.
    pub target: String,
}

/// The queries the issue scores: the fire in the captions' words and in words no caption
/// uses, and two classes.
pub fn default_queries() -> Vec<QueryTarget> {
    [("burning building", "fire"), ("a house on fire", "fire"), ("trees", "tree"), ("a road", "road")]
        .iter()
        .map(|(q, t)| QueryTarget { query: q.to_string(), target: t.to_string() })
        .collect()
}

/// Held-out towns: world seeds 900001 on (no `clip-dataset` run draws a seed this way), the
/// styles in turn, one fire each.
pub fn held_out_towns(n: usize) -> Vec<WorldSpec> {
    (0..n).map(|i| held_out_town(900_001 + i as u64)).collect()
}

/// The town of world seed `seed` as [`held_out_towns`] makes it: 1 km at 1 m/px, style by
/// seed (900001 dense centre, 900002 suburb, 900003 industrial, ...), one fire.
pub fn held_out_town(seed: u64) -> WorldSpec {
    let style = 1 + (seed.wrapping_sub(900_001) % 3) as u8;
    WorldSpec { seed, size_m: 1000.0, gsd: 1.0, style: Style::from_number(style).expect("styles 1-3"), fires: 1 }
}

#[derive(Debug, Clone, Serialize)]
pub struct TownScore {
    pub seed: u64,
    pub style: u8,
    pub auc: f64,
    /// Share of cells whose belief is above the target's best cell (the target is in the top
    /// 5 % when this is below 0.05).
    pub above_best_target_cell: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct QueryScore {
    pub query: String,
    pub target: String,
    pub mean_auc: f64,
    /// Towns where the target's best cell is in the top 5 % of cells.
    pub top5_towns: usize,
    pub towns: Vec<TownScore>,
}

#[derive(Debug, Clone, Serialize)]
pub struct BeliefEval {
    pub templates: Vec<String>,
    pub negatives: Vec<String>,
    pub cells: usize,
    pub mean_belief_s: f64,
    pub queries: Vec<QueryScore>,
}

/// The target cells of a world on an `n` x `n` grid: a cell is a target where at least half
/// its pixels are of the class (or, for "fire", where any pixel is of a burning building).
fn target_cells(world: &crate::world::World, target: &str, n: usize) -> Result<Vec<bool>> {
    let (h, w) = (world.height, world.width);
    let hit: Box<dyn Fn(usize) -> bool> = if target == "fire" {
        let burning = world.meta.burning.clone();
        Box::new(move |i| burning.contains(&(world.instances[i] as u32)))
    } else {
        let id = world
            .meta
            .classes
            .iter()
            .find(|c| c.name == target)
            .map(|c| c.id)
            .ok_or_else(|| Error::invalid("target", format!("no class {target:?} in the world")))?;
        Box::new(move |i| world.classes[i] == id)
    };
    let mut count = vec![0usize; n * n];
    let mut total = vec![0usize; n * n];
    for y in 0..h {
        for x in 0..w {
            let c = (y * n / h) * n + x * n / w;
            total[c] += 1;
            count[c] += hit(y * w + x) as usize;
        }
    }
    Ok((0..n * n)
        .map(|c| if target == "fire" { count[c] > 0 } else { 2 * count[c] >= total[c] && total[c] > 0 })
        .collect())
}

/// Belief maps of every query over every town, scored against the ground truth.
pub fn belief_eval(
    engine: &Engine,
    weights: &ClipWeights,
    tok: &ClipTokenizer,
    towns: &[WorldSpec],
    queries: &[QueryTarget],
    p: &BeliefParams,
) -> Result<BeliefEval> {
    let clip = GpuClip::new(engine, weights.clone())?;
    let mut scores: Vec<QueryScore> = queries
        .iter()
        .map(|q| QueryScore {
            query: q.query.clone(),
            target: q.target.clone(),
            mean_auc: 0.0,
            top5_towns: 0,
            towns: Vec::new(),
        })
        .collect();
    let mut secs = 0.0;
    for spec in towns {
        let world = crate::world::generate(spec)?;
        let rgb: Vec<f32> = world.rgb.iter().map(|&v| v as f32).collect();
        for (q, s) in queries.iter().zip(scores.iter_mut()) {
            let t0 = Instant::now();
            let (belief, _, _) = generate(&engine.ctx, &clip, tok, &rgb, world.height, world.width, &q.query, p)?;
            secs += t0.elapsed().as_secs_f64();
            let truth = target_cells(&world, &q.target, p.size)?;
            let v: Vec<f64> = belief.data.iter().map(|&x| if x.is_nan() { 0.0 } else { x as f64 }).collect();
            let (mut pos, mut neg) = (Vec::new(), Vec::new());
            for (i, &t) in truth.iter().enumerate() {
                if t {
                    pos.push(v[i])
                } else {
                    neg.push(v[i])
                }
            }
            let best = pos.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let above = v.iter().filter(|&&x| x > best).count() as f64 / v.len() as f64;
            s.towns.push(TownScore {
                seed: spec.seed,
                style: spec.style.number(),
                auc: crate::eval::auc(&pos, &neg),
                above_best_target_cell: above,
            });
        }
    }
    for s in &mut scores {
        let ok: Vec<f64> = s.towns.iter().map(|t| t.auc).filter(|a| a.is_finite()).collect();
        s.mean_auc = ok.iter().sum::<f64>() / ok.len().max(1) as f64;
        s.top5_towns = s.towns.iter().filter(|t| t.above_best_target_cell < 0.05).count();
    }
    Ok(BeliefEval {
        templates: p.templates.clone(),
        negatives: p.negatives.clone(),
        cells: p.size,
        mean_belief_s: secs / (towns.len() * queries.len()).max(1) as f64,
        queries: scores,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::clip_data::{ClipDataParams, ClipDataSpec, CAPTION_VERSION};

    fn tiny_data(dir: &Path) {
        let params = ClipDataParams {
            caption_version: CAPTION_VERSION,
            towns: 2,
            seed: 4,
            size_m: 300.0,
            gsd: 1.0,
            window: 150,
            stride: 150,
            res: 16,
            captions_per_window: 3,
        };
        crate::app::clip_dataset::clip_dataset(&ClipDataSpec { params, out: dir.to_path_buf(), shard: None }).unwrap();
    }

    fn spec(data: &Path, out: &Path, steps: u64, resume: Option<PathBuf>) -> TrainClipSpec {
        TrainClipSpec {
            data: data.to_path_buf(),
            val: Some(data.to_path_buf()),
            out: out.to_path_buf(),
            checkpoint: out.with_extension("ckpt"),
            resume,
            run: ClipRun {
                size: ClipSize {
                    hidden: 16,
                    layers: 1,
                    text_layers: 1,
                    heads: 2,
                    res: 16,
                    patch: 8,
                    context: 12,
                    projection: 16,
                },
                settings: OptimSettings { lr: 2e-3, warmup: 2, weight_decay: 0.01, clip: 1.0, ema_decay: 0.9 },
                batch: 8,
                seed: 3,
                fire_share: 0.2,
            },
            steps,
            val_every: 0,
            val_windows: 64,
            checkpoint_every_s: 1e9,
            eval_towns: 0,
        }
    }

    fn tensors(dir: &Path) -> std::collections::BTreeMap<String, crate::model::tensors::Tensor> {
        ClipWeights::load(dir).unwrap().tensors
    }

    #[test]
    fn a_resumed_run_ends_where_an_uninterrupted_one_does_and_writes_a_loadable_model() {
        let tmp = tempfile::tempdir().unwrap();
        let data = tmp.path().join("data");
        tiny_data(&data);
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        let whole = train_clip(&spec(&data, &a, 8, None), None).unwrap();
        assert_eq!(whole.steps, 8);
        train_clip(&spec(&data, &b, 4, None), None).unwrap();
        let resumed = train_clip(&spec(&data, &b, 8, Some(b.with_extension("ckpt"))), None).unwrap();
        assert_eq!(resumed.resumed_from, Some(4));
        // the checkpoints (f32: parameters, EMA, moments) agree
        let ck = |p: &Path| {
            crate::model::tensors::read_tensors(&std::fs::read(p.with_extension("ckpt")).unwrap(), "ck").unwrap()
        };
        let (ca, cb) = (ck(&a), ck(&b));
        assert_eq!(ca.len(), cb.len());
        let mut moved = 0f32;
        for (n, t) in &ca {
            let d = t.data.iter().zip(&cb[n].data).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
            assert!(d < 1e-5, "{n} differs by {d}");
            if let Some(e) = n.strip_prefix("param.").and_then(|k| ca.get(&format!("ema.{k}"))) {
                moved = moved.max(t.data.iter().zip(&e.data).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max));
            }
        }
        assert!(moved > 1e-4, "training moved the parameters away from their EMA");
        assert_eq!(tensors(&a).len(), tensors(&b).len());
        // the model directory is whole and reads as a CLIP with its tokenizer
        for f in ["config.json", "model.safetensors", "tokenizer.json", "training.json", "training.png"] {
            assert!(a.join(f).exists(), "{f} missing");
        }
        let (w, tok) = crate::app::belief::load_clip(Some(&a)).unwrap();
        assert_eq!(w.config.vision_config.image_size, 16);
        assert_eq!(tok.context, 12);
        let h: serde_json::Value = serde_json::from_slice(&std::fs::read(a.join("training.json")).unwrap()).unwrap();
        assert_eq!(h["history"]["validations"].as_array().map(|v| v.len()), Some(1));
        // a weights file is not a checkpoint
        let e = train_clip(&spec(&data, &b, 9, Some(a.join("model.safetensors"))), None).err().unwrap();
        assert!(e.to_string().contains("not a training checkpoint of this kind (diffippo-gpu CLIP"), "{e}");
    }

    #[test]
    fn the_model_directory_never_replaces_a_directory_that_is_not_one() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("photos");
        std::fs::create_dir(&out).unwrap();
        std::fs::write(out.join("keep.jpg"), b"x").unwrap();
        let e = write_model_dir(&out, |_| Ok(())).unwrap_err();
        assert!(e.to_string().contains("not a model directory"), "{e}");
        assert!(out.join("keep.jpg").exists());
        // a failing writer leaves nothing behind
        let fresh = tmp.path().join("fresh");
        assert!(write_model_dir(&fresh, |_| Err(Error::invalid("x", "fails"))).is_err());
        assert!(!fresh.exists());
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 1, "no temporary directory is left");
    }

    #[test]
    fn target_cells_and_the_auc_see_the_burning_building() {
        let spec = held_out_towns(1)[0];
        let world = crate::world::generate(&WorldSpec { size_m: 300.0, ..spec }).unwrap();
        let fire = target_cells(&world, "fire", 64).unwrap();
        let n = fire.iter().filter(|&&f| f).count();
        assert!(n > 0 && n < 64 * 64 / 4, "{n} fire cells");
        assert!(target_cells(&world, "unicorn", 64).is_err());
        let roads = target_cells(&world, "road", 64).unwrap();
        assert!(roads.iter().any(|&r| r));
    }
}

#[cfg(test)]
mod learning {
    use crate::model::clip::{ClipConfig, ClipTokenizer, ClipWeights};
    use crate::train::clip::*;
    use crate::train::clip_data::{ClipDataParams, ClipDataSpec, CAPTION_VERSION};
    use crate::train::optim::OptimSettings;
    use candle_core::Tensor;

    /// Mean cosine of the positive pairs of `batch` minus that of its negatives.
    fn margin(tr: &ClipTrainer, batch: &ClipBatch) -> f64 {
        let unit = |x: Tensor| x.broadcast_div(&x.sqr().unwrap().sum_keepdim(1).unwrap().sqrt().unwrap()).unwrap();
        let img = unit(tr.clip.image_features(&batch.pixels).unwrap());
        let txt = unit(tr.clip.text_features(&batch.ids).unwrap());
        let cos: Vec<f32> = img.matmul(&txt.t().unwrap()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let lab: Vec<f32> = batch.labels.flatten_all().unwrap().to_vec1().unwrap();
        let mean = |sign: f32| {
            let v: Vec<f64> = cos.iter().zip(&lab).filter(|(_, &l)| l == sign).map(|(&c, _)| c as f64).collect();
            v.iter().sum::<f64>() / v.len().max(1) as f64
        };
        mean(1.0) - mean(-1.0)
    }

    #[test]
    fn a_tiny_clip_learns_to_match_windows_and_captions() {
        let dir = tempfile::tempdir().unwrap();
        let params = ClipDataParams {
            caption_version: CAPTION_VERSION,
            towns: 3,
            seed: 11,
            size_m: 400.0,
            gsd: 1.0,
            window: 224,
            stride: 112,
            res: 16,
            captions_per_window: 4,
        };
        let spec = ClipDataSpec { params, out: dir.path().to_path_buf(), shard: None };
        crate::app::clip_dataset::clip_dataset(&spec).unwrap();
        let data = ClipData::load(dir.path()).unwrap();
        assert_eq!(data.samples.len(), 3 * 9);
        let tok = ClipTokenizer::load(&dir.path().join("tokenizer.json"), 16).unwrap();
        let vocab = tok.inner().get_vocab_size(true);
        let cfg: ClipConfig = serde_json::from_value(serde_json::json!({
            "projection_dim": 32,
            "text_config": {"vocab_size": vocab, "hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1,
                            "num_attention_heads": 2, "max_position_embeddings": 16},
            "vision_config": {"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1,
                              "num_attention_heads": 2, "image_size": 16, "patch_size": 8}
        }))
        .unwrap();
        let settings = OptimSettings { lr: 3e-3, warmup: 5, weight_decay: 1e-4, clip: 1.0, ema_decay: 0.9 };
        let mut tr = ClipTrainer::new(&ClipWeights::random(cfg, 3).unwrap(), settings, true).unwrap();
        let probe = ClipBatch::draw(&data, &tok, 27, 99, 0, 0.0).unwrap();
        let (loss0, margin0) = (tr.loss(&probe).unwrap().to_scalar::<f32>().unwrap(), margin(&tr, &probe));
        for step in 0..60 {
            let b = ClipBatch::draw(&data, &tok, 16, 1, step, 0.1).unwrap();
            let (l, g) = tr.step(&b).unwrap();
            assert!(l.is_finite() && g.is_finite());
        }
        let (loss1, margin1) = (tr.loss(&probe).unwrap().to_scalar::<f32>().unwrap(), margin(&tr, &probe));
        assert!(loss1 < 0.5 * loss0, "loss {loss0} -> {loss1}");
        assert!(margin1 > margin0 + 0.05 && margin1 > 0.05, "positive-negative cosine margin {margin0} -> {margin1}");
        assert!(tr.opt.state_is_detached());
        let w = tr.weights(true).unwrap();
        assert!(w.tensors.contains_key("logit_bias") && w.tensors.contains_key("text_projection.weight"));
    }
}
