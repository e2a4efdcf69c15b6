//! Open-vocabulary belief maps of an aerial image (and CLIP embeddings), written with the
//! previews a user looks at: the map, a binary mask and an overlay on the image.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::belief::openvocab::{generate, image_embedding, text_embeddings, BeliefParams, BeliefTimings};
use crate::error::{Error, Result};
use crate::gpu::Engine;
use crate::io::atomic_write;
use crate::io::image::{read_rgb, save_png};
use crate::map::BeliefMap;
use crate::model::clip::{ClipTokenizer, ClipWeights, GpuClip, SHIPPED_DIR, SHIPPED_TOKENIZER};

/// The CLIP checkpoint in `dir`, or the shipped one (weights/clip-aerial, embedded in the
/// binary) without: weights and tokenizer.
pub fn load_clip(dir: Option<&Path>) -> Result<(ClipWeights, ClipTokenizer)> {
    let Some(dir) = dir else {
        let w = ClipWeights::shipped()?;
        let tok = ClipTokenizer::from_bytes(
            SHIPPED_TOKENIZER,
            &Path::new(SHIPPED_DIR).join("tokenizer.json"),
            w.config.text_config.max_position_embeddings,
        )?;
        return Ok((w, tok));
    };
    let w = ClipWeights::load(dir)?;
    let tok = ClipTokenizer::load(&dir.join("tokenizer.json"), w.config.text_config.max_position_embeddings)?;
    Ok((w, tok))
}

/// What a belief run wrote and how long it took (also written as `belief.json`).
#[derive(Debug, Clone, Serialize)]
pub struct BeliefReport {
    pub image: String,
    pub image_size: [usize; 2],
    pub query: String,
    pub clip: Option<String>,
    pub params: BeliefParams,
    pub tau: f64,
    pub rho: f64,
    pub removed_cells: usize,
    pub timings: BeliefTimings,
    pub total_s: f64,
    pub adapter: String,
}

/// The belief map of `query` over `image`, written to `out`: belief.npy, belief.png, mask.png
/// (belief >= `tau`), overlay.png (blended by `rho`) and belief.json.
pub fn belief(
    engine: &Engine,
    clip_dir: Option<&Path>,
    image: &Path,
    query: &str,
    p: &BeliefParams,
    tau: f64,
    rho: f64,
    out: &Path,
) -> Result<(BeliefMap, BeliefReport)> {
    for (what, v) in [("tau", tau), ("rho", rho)] {
        if !(0.0..=1.0).contains(&v) {
            return Err(Error::invalid(what, format!("{v} is not in [0, 1]")));
        }
    }
    if query.trim().is_empty() {
        return Err(Error::invalid("query", "empty query"));
    }
    let (w, tok) = load_clip(clip_dir)?;
    let img = read_rgb(image)?;
    let (iw, ih) = (img.width() as usize, img.height() as usize);
    let rgb: Vec<f32> = img.as_raw().iter().map(|&v| v as f32).collect();
    let clip = GpuClip::new(engine, w)?;
    let t0 = std::time::Instant::now();
    let (belief, _scores, timings) = generate(&engine.ctx, &clip, &tok, &rgb, ih, iw, query, p)?;
    let total_s = t0.elapsed().as_secs_f64();
    let report = crate::io::staged(out, |out| {
        belief.save_npy(&out.join("belief.npy"))?;
        belief.save_png(&out.join("belief.png"))?;
        let n = belief.height;
        let mask = image::GrayImage::from_fn(n as u32, n as u32, |x, y| {
            let v = belief.data[y as usize * n + x as usize];
            image::Luma([if v as f64 >= tau { 255 } else { 0 }])
        });
        save_png(&image::DynamicImage::ImageLuma8(mask), &out.join("mask.png"))?;
        let ov = crate::render::overlay_image(&img, &belief.data, n, n, rho);
        save_png(&image::DynamicImage::ImageRgb8(ov), &out.join("overlay.png"))?;
        let report = BeliefReport {
            image: image.display().to_string(),
            image_size: [iw, ih],
            query: query.to_string(),
            clip: Some(clip_dir.map_or_else(|| format!("{SHIPPED_DIR} (shipped)"), |c| c.display().to_string())),
            params: p.clone(),
            tau,
            rho,
            removed_cells: belief.data.iter().filter(|v| v.is_nan()).count(),
            timings,
            total_s,
            adapter: engine.adapter_label(),
        };
        let text = serde_json::to_string_pretty(&report).map_err(|e| Error::invalid("json", e.to_string()))?;
        atomic_write(&out.join("belief.json"), |w| w.write_all(text.as_bytes()))?;
        Ok(report)
    })?;
    Ok((belief, report))
}

#[derive(Debug, Clone, Serialize)]
pub struct ImageEmbedding {
    pub file: PathBuf,
    pub embedding: Vec<f32>,
}

#[derive(Debug, Clone, Serialize)]
pub struct TextEmbedding {
    pub text: String,
    pub embedding: Vec<f32>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Embeddings {
    pub images: Vec<ImageEmbedding>,
    pub texts: Vec<TextEmbedding>,
    /// Cosine similarity of image i and text j.
    pub cosine: Vec<Vec<f64>>,
}

/// Unit-normalised CLIP embeddings of `images` and `texts` and their cosine similarities.
pub fn embed(engine: &Engine, clip_dir: Option<&Path>, images: &[PathBuf], texts: &[String]) -> Result<Embeddings> {
    if images.is_empty() && texts.is_empty() {
        return Err(Error::invalid("image", "nothing to embed: give images or texts"));
    }
    let (w, tok) = load_clip(clip_dir)?;
    let clip = GpuClip::new(engine, w)?;
    let mut ie = Vec::new();
    for p in images {
        let img = read_rgb(p)?;
        let rgb: Vec<f32> = img.as_raw().iter().map(|&v| v as f32).collect();
        let embedding = image_embedding(&engine.ctx, &clip, &rgb, img.height() as usize, img.width() as usize)?;
        ie.push(ImageEmbedding { file: p.clone(), embedding });
    }
    let te = if texts.is_empty() { Vec::new() } else { text_embeddings(&engine.ctx, &clip, &tok, texts, &[])? };
    let cosine = ie
        .iter()
        .map(|i| te.iter().map(|t| i.embedding.iter().zip(t).map(|(a, b)| (*a as f64) * (*b as f64)).sum()).collect())
        .collect();
    let texts = texts.iter().zip(te).map(|(t, embedding)| TextEmbedding { text: t.clone(), embedding }).collect();
    Ok(Embeddings { images: ie, texts, cosine })
}
