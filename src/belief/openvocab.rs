//! The paper's open-vocabulary belief map generator (steps 1-9): sliding windows over an RGB
//! image, CLIP image-text cosine similarity per window, the mean over the windows covering
//! each cell, normalisation to [0, 1], Gaussian smoothing and thresholding (removed cells
//! NaN). The CPU twin of the crop kernel lives here too.

use std::time::Instant;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::gpu::{upload, GpuContext};
use crate::map::{normalise, BeliefMap};
use crate::model::clip::gpu::GpuClip;
use crate::model::clip::{pooled_position, ClipTokenizer};

/// How cells are removed after normalisation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", content = "value", rename_all = "lowercase")]
pub enum Threshold {
    None,
    /// Cells below kappa (in [0, 1]) are removed.
    Fixed(f64),
    /// Cells below the p-th percentile (0-100) are removed.
    Percentile(f64),
    /// Cells below Otsu's threshold are removed.
    Otsu,
}

impl std::str::FromStr for Threshold {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let num = |v: &str| v.parse::<f64>().map_err(|_| format!("{v:?} is not a number"));
        match s.split_once(':') {
            None if s == "otsu" => Ok(Threshold::Otsu),
            None if s == "none" => Ok(Threshold::None),
            Some(("fixed", v)) => {
                let k = num(v)?;
                if (0.0..=1.0).contains(&k) {
                    Ok(Threshold::Fixed(k))
                } else {
                    Err(format!("fixed:{k}: kappa must be in [0, 1]"))
                }
            }
            Some(("percentile", v)) => {
                let p = num(v)?;
                if (0.0..=100.0).contains(&p) {
                    Ok(Threshold::Percentile(p))
                } else {
                    Err(format!("percentile:{p}: p must be in [0, 100]"))
                }
            }
            _ => Err(format!("{s:?}: expected fixed:K, percentile:P, otsu or none")),
        }
    }
}

/// `belief`'s and `eval-clip`'s windows and dense weight (BeliefParams' defaults are the
/// paper's 224 px windows and no dense map): with the shipped CLIP these meet every target of
/// issue 25 on the held-out towns (BENCHMARKS.md).
pub const BELIEF_WINDOW: usize = 112;
pub const BELIEF_DENSE: f64 = 0.5;
/// Windows per GPU batch, at most, for `belief` and [`BeliefParams`]' default (64 made the
/// default 289-window map 0.86x as long as 16 on llvmpipe, BENCHMARKS.md).
pub const BELIEF_BATCH: usize = 64;

#[derive(Debug, Clone, Serialize)]
pub struct BeliefParams {
    pub window: usize,
    pub stride: usize,
    /// Gaussian smoothing in cells (0 = none).
    pub sigma: f64,
    pub threshold: Threshold,
    /// Side of the output map (cells).
    pub size: usize,
    /// Prompt templates with `{}` for the query; their text embeddings are averaged.
    pub templates: Vec<String>,
    /// Negative queries: with any, a window's score is the softmax probability of the query
    /// against them (CLIP's logit scale), instead of the cosine similarity.
    pub negatives: Vec<String>,
    /// Windows per GPU batch, at most (the windows run in batches of equal size).
    pub batch: usize,
    /// Weight of the dense map: with w > 0 the belief is z(window map) + w z(patch map), the
    /// patch map scoring every patch token of every window through the last layer's value
    /// path (MaskCLIP) and z standardising a map over its cells; 0 is the paper's window mean.
    pub dense: f64,
}

impl Default for BeliefParams {
    fn default() -> Self {
        BeliefParams {
            window: 224,
            stride: 112,
            sigma: 1.0,
            threshold: Threshold::None,
            size: 256,
            templates: vec!["an aerial photo of {}".into()],
            negatives: Vec::new(),
            batch: BELIEF_BATCH,
            dense: 0.0,
        }
    }
}

/// Window origins (x, y) covering a `w` x `h` image with side `win` at `stride`, the last
/// row and column flush with the border.
pub fn windows(h: usize, w: usize, win: usize, stride: usize) -> Vec<(usize, usize)> {
    let axis = |n: usize| -> Vec<usize> {
        let mut v: Vec<usize> = (0..=n - win).step_by(stride).collect();
        if *v.last().unwrap() != n - win {
            v.push(n - win);
        }
        v
    };
    let (xs, ys) = (axis(w), axis(h));
    ys.iter().flat_map(|&y| xs.iter().map(move |&x| (x, y))).collect()
}

/// Mean score of the windows covering each cell centre of an n x n grid over the image.
pub fn aggregate(scores: &[f64], origins: &[(usize, usize)], win: usize, h: usize, w: usize, n: usize) -> Vec<f64> {
    let squares: Vec<[f64; 3]> = origins.iter().map(|&(x, y)| [x as f64, y as f64, win as f64]).collect();
    aggregate_squares(scores, &squares, h, w, n)
}

/// Mean score of the squares [x, x + side) x [y, y + side) (image pixels) covering each cell
/// centre of an n x n grid over the image; NaN where none does.
pub fn aggregate_squares(scores: &[f64], squares: &[[f64; 3]], h: usize, w: usize, n: usize) -> Vec<f64> {
    let mut sum = vec![0.0; n * n];
    let mut cnt = vec![0usize; n * n];
    // the cells whose centre c(k) = (k + 0.5) len / n lies in [lo, hi)
    let cells = |lo: f64, hi: f64, len: usize| {
        let centre = move |k: usize| (k as f64 + 0.5) * len as f64 / n as f64;
        let first = ((lo * n as f64 / len as f64 - 0.5).floor().max(0.0) as usize).min(n);
        let last = ((hi * n as f64 / len as f64 + 0.5).ceil().max(0.0) as usize).min(n);
        (first..last).filter(move |&k| centre(k) >= lo && centre(k) < hi)
    };
    for (&s, &[x0, y0, side]) in scores.iter().zip(squares) {
        for i in cells(y0, y0 + side, h) {
            for j in cells(x0, x0 + side, w) {
                sum[i * n + j] += s;
                cnt[i * n + j] += 1;
            }
        }
    }
    sum.iter().zip(&cnt).map(|(s, &c)| if c > 0 { s / c as f64 } else { f64::NAN }).collect()
}

/// The patch squares of a window of side `win` at (x0, y0) cut into g x g patches, row-major
/// as the vision tower orders its patch tokens.
pub fn patch_squares(x0: usize, y0: usize, win: usize, g: usize) -> impl Iterator<Item = [f64; 3]> {
    let side = win as f64 / g as f64;
    (0..g * g).map(move |k| [x0 as f64 + (k % g) as f64 * side, y0 as f64 + (k / g) as f64 * side, side])
}

/// (v - mean) / standard deviation over the finite values (NaN stays NaN; a constant map
/// becomes 0).
pub fn standardise(v: &mut [f64]) {
    let finite: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if finite.is_empty() {
        return;
    }
    let m = finite.iter().sum::<f64>() / finite.len() as f64;
    let sd = (finite.iter().map(|x| (x - m).powi(2)).sum::<f64>() / finite.len() as f64).sqrt();
    v.iter_mut().for_each(|x| *x = if sd > 0.0 { (*x - m) / sd } else { 0.0 * *x });
}

/// Separable Gaussian blur of an n x n map (edges clamped, truncated at 3 sigma).
pub fn gaussian_smooth(v: &[f64], n: usize, sigma: f64) -> Vec<f64> {
    crate::map::gaussian_blur(v, n, n, sigma, crate::map::Edge::Clamp)
}

/// Otsu's threshold of values in [0, 1] (256 bins): the level maximising the between-class
/// variance.
pub fn otsu(v: &[f64]) -> f64 {
    let mut hist = [0usize; 256];
    let vals: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    for &x in &vals {
        hist[((x.clamp(0.0, 1.0) * 255.0).round()) as usize] += 1;
    }
    let total = vals.len() as f64;
    let sum_all: f64 = hist.iter().enumerate().map(|(i, &c)| i as f64 * c as f64).sum();
    let (mut w0, mut sum0, mut best, mut level) = (0.0, 0.0, -1.0, 0usize);
    for (t, &c) in hist.iter().enumerate() {
        w0 += c as f64;
        if w0 == 0.0 || w0 == total {
            continue;
        }
        sum0 += t as f64 * c as f64;
        let (m0, m1) = (sum0 / w0, (sum_all - sum0) / (total - w0));
        let between = w0 * (total - w0) * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            level = t;
        }
    }
    (level as f64 + 0.5) / 255.0
}

/// The cut level of `t` on the normalised map (None: keep everything).
pub fn threshold_level(v: &[f64], t: Threshold) -> Option<f64> {
    match t {
        Threshold::None => None,
        Threshold::Fixed(k) => Some(k),
        Threshold::Otsu => Some(otsu(v)),
        Threshold::Percentile(p) => {
            let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
            s.sort_by(|a, b| a.total_cmp(b));
            if s.is_empty() {
                return None;
            }
            let idx = ((p / 100.0) * (s.len() - 1) as f64).round() as usize;
            Some(s[idx])
        }
    }
}

/// CLIP's preprocessing: per-channel mean and standard deviation of pixels in [0, 1].
pub const CLIP_MEAN: [f64; 3] = [0.48145466, 0.4578275, 0.40821073];
pub const CLIP_STD: [f64; 3] = [0.26862954, 0.26130258, 0.27577711];

/// CPU twin of nn_crops.wgsl for one window: (3, s, s) normalised pixels.
pub fn crop_cpu(image: &[f32], w_img: usize, x0: usize, y0: usize, win: usize, s: usize) -> Vec<f64> {
    let px = resample_window(image, w_img, x0, y0, win, s);
    px.iter().enumerate().map(|(i, &v)| (v as f64 / 255.0 - CLIP_MEAN[i / (s * s)]) / CLIP_STD[i / (s * s)]).collect()
}

/// The window of side `win` at (x0, y0) of an interleaved RGB image (values 0-255) resampled
/// to s x s as the crop kernel and CLIP's preprocessing do (bicubic, a = -0.5, widened by
/// the scale when shrinking, rounded to bytes after each pass): (3, s, s) bytes.
pub fn resample_window(image: &[f32], w_img: usize, x0: usize, y0: usize, win: usize, s: usize) -> Vec<u8> {
    let cubic = |x: f64| {
        let a = -0.5;
        let t = x.abs();
        if t < 1.0 {
            ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0
        } else if t < 2.0 {
            (((t - 5.0) * t + 8.0) * t - 4.0) * a
        } else {
            0.0
        }
    };
    let scale = win as f64 / s as f64;
    let fs = scale.max(1.0);
    let support = 2.0 * fs;
    let range = |c: f64| {
        ((c - support + 0.5).floor().max(0.0) as usize, ((c + support + 0.5).floor().min(win as f64)) as usize)
    };
    let mut out = vec![0u8; 3 * s * s];
    for ch in 0..3 {
        for oy in 0..s {
            let cy = (oy as f64 + 0.5) * scale;
            let (ya, yb) = range(cy);
            for ox in 0..s {
                let cx = (ox as f64 + 0.5) * scale;
                let (xa, xb) = range(cx);
                let (mut acc, mut wy_sum) = (0.0, 0.0);
                for y in ya..yb {
                    let wy = cubic((y as f64 + 0.5 - cy) / fs);
                    let (mut row, mut wx_sum) = (0.0, 0.0);
                    for x in xa..xb {
                        let wx = cubic((x as f64 + 0.5 - cx) / fs);
                        row += wx * image[((y0 + y) * w_img + x0 + x) * 3 + ch] as f64;
                        wx_sum += wx;
                    }
                    acc += wy * (row / wx_sum + 0.5).floor().clamp(0.0, 255.0);
                    wy_sum += wy;
                }
                out[(ch * s + oy) * s + ox] = (acc / wy_sum + 0.5).floor().clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

fn unit(v: &mut [f32]) {
    let n = v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt().max(1e-12);
    v.iter_mut().for_each(|x| *x = (*x as f64 / n) as f32);
}

/// The token ids of `prompts`, each cut to the same length L, and L. The text tower is causal
/// and pools each text at its end token, so nothing after the last end token of the batch
/// reaches the embeddings: the tower runs L positions, not the whole context (about 10 of 77
/// for a short query).
pub fn prompt_ids(tok: &ClipTokenizer, prompts: &[String]) -> Result<(Vec<u32>, usize)> {
    let rows: Vec<Vec<u32>> = prompts.iter().map(|p| tok.encode(p)).collect::<Result<_>>()?;
    let len = rows.iter().map(|r| pooled_position(r) + 1).max().unwrap_or(1);
    Ok((rows.iter().flat_map(|r| r[..len].iter().copied()).collect(), len))
}

/// Unit text embeddings of `texts` (each averaged over `templates` and renormalised).
pub fn text_embeddings(
    ctx: &GpuContext,
    clip: &GpuClip,
    tok: &ClipTokenizer,
    texts: &[String],
    templates: &[String],
) -> Result<Vec<Vec<f32>>> {
    let templates: Vec<String> = if templates.is_empty() { vec!["{}".into()] } else { templates.to_vec() };
    let prompts: Vec<String> = texts.iter().flat_map(|q| templates.iter().map(move |t| t.replace("{}", q))).collect();
    let (ids, len) = prompt_ids(tok, &prompts)?;
    let tower = clip.text(ctx, prompts.len(), len)?;
    let emb = clip.embed_texts(ctx, &tower, &ids)?;
    let pd = clip.weights.config.projection_dim;
    let nt = templates.len();
    Ok((0..texts.len())
        .map(|q| {
            let mut mean = vec![0f32; pd];
            for t in 0..nt {
                let mut e = emb[(q * nt + t) * pd..(q * nt + t + 1) * pd].to_vec();
                unit(&mut e);
                mean.iter_mut().zip(&e).for_each(|(m, v)| *m += v / nt as f32);
            }
            unit(&mut mean);
            mean
        })
        .collect())
}

/// The unit-normalised embedding of an RGB image (`w` x `h`, 0..255 row-major): its centred
/// square, resized to the model's input.
pub fn image_embedding(ctx: &GpuContext, clip: &GpuClip, rgb: &[f32], h: usize, w: usize) -> Result<Vec<f32>> {
    let side = w.min(h);
    let image = upload(ctx, "image", rgb);
    let origin = [((w - side) / 2) as f32, ((h - side) / 2) as f32];
    let obuf = upload(ctx, "origin", &origin);
    let tower = clip.vision(ctx, 1)?;
    let crops = clip.crops(ctx, &image, h, w, side, &obuf, &tower);
    let mut e = clip.embed_crops(ctx, &crops, &tower)?;
    unit(&mut e);
    Ok(e)
}

#[derive(Debug, Clone, Serialize)]
pub struct BeliefTimings {
    pub text_s: f64,
    pub windows_s: f64,
    pub post_s: f64,
    pub windows: usize,
    /// Windows per GPU batch (the windows split into equal batches of at most --batch).
    pub batch: usize,
}

/// The belief map of `query` over an RGB image (H x W x 3, 0..255).
pub fn generate(
    ctx: &GpuContext,
    clip: &GpuClip,
    tok: &ClipTokenizer,
    rgb: &[f32],
    h: usize,
    w: usize,
    query: &str,
    p: &BeliefParams,
) -> Result<(BeliefMap, Vec<f64>, BeliefTimings)> {
    if p.window == 0 || p.stride == 0 || p.size < 2 || p.batch == 0 {
        return Err(Error::invalid("window", "window, stride and batch must be positive and size at least 2"));
    }
    if p.window > h || p.window > w {
        return Err(Error::invalid("window", format!("{} px does not fit the {w} x {h} image", p.window)));
    }
    if !(p.sigma >= 0.0 && p.sigma.is_finite()) {
        return Err(Error::invalid("sigma", format!("{} is not a non-negative number", p.sigma)));
    }
    let t0 = Instant::now();
    let mut texts = vec![query.to_string()];
    texts.extend(p.negatives.iter().cloned());
    let temb = text_embeddings(ctx, clip, tok, &texts, &p.templates)?;
    let text_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let origins = windows(h, w, p.window, p.stride);
    let image = upload(ctx, "image", rgb);
    let pd = clip.weights.config.projection_dim;
    let scale = clip.weights.get("logit_scale").data[0].exp() as f64;
    let mut scores = Vec::with_capacity(origins.len());
    // batches of equal size, at most p.batch: 49 windows run as 4 x 13, not 4 x 16 with 15
    // padding crops in the last
    let b = origins.len().div_ceil(origins.len().div_ceil(p.batch));
    let dense = p.dense > 0.0;
    let tower = if dense { clip.vision_dense(ctx, b)? } else { clip.vision(ctx, b)? };
    let obuf = crate::gpu::scratch(ctx, "origins", 2 * b);
    let crops = clip.crops(ctx, &image, h, w, p.window, &obuf, &tower);
    // the query's cosine, or its softmax probability against the negatives
    let score = |emb: &[f32]| {
        let mut e = emb.to_vec();
        unit(&mut e);
        let cos: Vec<f64> =
            temb.iter().map(|t| t.iter().zip(&e).map(|(a, b)| (*a as f64) * (*b as f64)).sum()).collect();
        if cos.len() == 1 {
            cos[0]
        } else {
            let m = cos.iter().fold(f64::NEG_INFINITY, |a, &c| a.max(c));
            let z: f64 = cos.iter().map(|c| ((c - m) * scale).exp()).sum();
            ((cos[0] - m) * scale).exp() / z
        }
    };
    let g = clip.weights.config.vision_config.image_size / clip.weights.config.vision_config.patch_size;
    let mut patch_scores = Vec::new();
    let mut squares = Vec::new();
    for chunk in origins.chunks(b) {
        let mut o: Vec<f32> = chunk.iter().flat_map(|&(x, y)| [x as f32, y as f32]).collect();
        o.resize(2 * b, 0.0);
        ctx.queue.write_buffer(&obuf, 0, bytemuck::cast_slice(&o));
        let (emb, tokens) = if dense {
            clip.embed_crops_dense(ctx, &crops, &tower)?
        } else {
            (clip.embed_crops(ctx, &crops, &tower)?, Vec::new())
        };
        for (k, &(x0, y0)) in chunk.iter().enumerate() {
            scores.push(score(&emb[k * pd..(k + 1) * pd]));
            if dense {
                // the window's patch tokens follow its class token
                let first = k * tower.seq + 1;
                patch_scores.extend((first..first + g * g).map(|r| score(&tokens[r * pd..(r + 1) * pd])));
                squares.extend(patch_squares(x0, y0, p.window, g));
            }
        }
    }
    let windows_s = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let n = p.size;
    let mut map = aggregate(&scores, &origins, p.window, h, w, n);
    if dense {
        let mut fine = aggregate_squares(&patch_scores, &squares, h, w, n);
        standardise(&mut map);
        standardise(&mut fine);
        map.iter_mut().zip(&fine).for_each(|(m, f)| *m += p.dense * f);
    }
    normalise(&mut map);
    let mut map = gaussian_smooth(&map, n, p.sigma);
    normalise(&mut map);
    let level = threshold_level(&map, p.threshold);
    let data: Vec<f32> = map.iter().map(|&v| if level.is_some_and(|l| v < l) { f32::NAN } else { v as f32 }).collect();
    let belief = BeliefMap::new(n, n, data, std::path::Path::new("generated belief"))?;
    let post_s = t2.elapsed().as_secs_f64();
    Ok((belief, scores, BeliefTimings { text_s, windows_s, post_s, windows: origins.len(), batch: b }))
}
