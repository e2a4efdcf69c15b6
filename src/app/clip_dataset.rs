//! `clip-dataset`: towns cut into captioned windows for training the project's CLIP, shard by
//! shard, resuming where a killed run stopped (see [`crate::train::clip_data`]).

use serde::Serialize;

use crate::error::Result;
use crate::train::clip_data::{load_town, write_town, ClipDataSpec, CONCEPTS};

/// At most this many tokens in the captions' BPE (CLIP's own has 49408; the captions need
/// far fewer, and the trainer stops when no pair repeats).
pub const TOKENIZER_VOCAB: usize = 1024;

/// What a run left in its directory (its shard's towns).
#[derive(Debug, Clone, Serialize)]
pub struct ClipDataReport {
    pub out: String,
    pub towns: usize,
    pub made: usize,
    pub windows: usize,
    pub captions: usize,
    /// Windows per concept.
    pub concept_windows: Vec<(String, usize)>,
    pub seconds: f64,
    /// tokenizer.json, once every town of the run is there.
    pub tokenizer: Option<String>,
}

pub fn clip_dataset(spec: &ClipDataSpec) -> Result<ClipDataReport> {
    spec.validate()?;
    spec.claim_directory()?;
    let indices = spec.indices();
    let todo: Vec<usize> = indices.iter().copied().filter(|&i| !spec.done(i)).collect();
    if todo.len() < indices.len() {
        tracing::info!(done = indices.len() - todo.len(), todo = todo.len(), "resuming: finished towns are kept");
    }
    let bar = crate::progress::bar(todo.len() as u64, "towns");
    let t0 = std::time::Instant::now();
    for &i in &todo {
        write_town(&spec.out, &spec.params, i)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    let mut per = vec![0usize; CONCEPTS.len()];
    let (mut windows, mut captions) = (0, 0);
    for &i in &indices {
        let town = load_town(&spec.out, i, &spec.params)?;
        windows += town.windows.len();
        for w in &town.windows {
            captions += w.captions.len();
            for (k, n) in per.iter_mut().enumerate() {
                *n += (w.concepts >> k & 1) as usize;
            }
        }
    }
    // the last shard to finish learns the tokenizer from every caption of the run
    let all = ClipDataSpec { params: spec.params.clone(), out: spec.out.clone(), shard: None };
    let tokenizer = spec.out.join("tokenizer.json");
    let complete = all.indices().into_iter().all(|i| spec.done(i));
    if complete && !tokenizer.is_file() {
        let mut texts = Vec::new();
        for i in all.indices() {
            let town = load_town(&spec.out, i, &spec.params)?;
            texts.extend(town.windows.into_iter().flat_map(|w| w.captions.into_iter().map(|c| c.text)));
        }
        let json = crate::model::clip::train_bpe(texts.iter(), TOKENIZER_VOCAB)?;
        crate::io::atomic_write(&tokenizer, |w| w.write_all(json.as_bytes()))?;
        tracing::info!(path = %tokenizer.display(), captions = texts.len(), "tokenizer learnt from the captions");
    }
    let seconds = t0.elapsed().as_secs_f64();
    tracing::info!(towns = indices.len(), made = todo.len(), windows, seconds, "clip dataset written");
    Ok(ClipDataReport {
        out: spec.out.display().to_string(),
        towns: indices.len(),
        made: todo.len(),
        windows,
        captions,
        concept_windows: CONCEPTS.iter().zip(per).map(|(c, n)| (c.name.to_string(), n)).collect(),
        seconds,
        tokenizer: tokenizer.is_file().then(|| tokenizer.display().to_string()),
    })
}
