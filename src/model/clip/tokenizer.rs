//! CLIP's tokenizer (tokenizer.json in the Hugging Face format) and where CLIP pools a text.

use std::path::{Path, PathBuf};

use super::CHECKPOINT_HELP;
use crate::error::{Error, Result};

/// Where CLIP pools a token row: the first position of its largest id (the end token), as the
/// reference does.
pub fn pooled_position(ids: &[u32]) -> usize {
    ids.iter().enumerate().max_by_key(|(i, &v)| (v, std::cmp::Reverse(*i))).map_or(0, |(i, _)| i)
}

/// CLIP's tokenizer: the `tokenizers` crate on tokenizer.json, start and end tokens from its
/// post-processor, truncated to the context (the end token kept last) and padded with the
/// end token, as Hugging Face's CLIPTokenizer does for the openai checkpoints.
pub struct ClipTokenizer {
    inner: tokenizers::Tokenizer,
    pub context: usize,
    pub start: u32,
    pub end: u32,
    file: PathBuf,
}

impl ClipTokenizer {
    pub fn load(path: &Path, context: usize) -> Result<Self> {
        let json = std::fs::read(path)
            .map_err(|e| Error::format(path, format!("not a tokenizer.json: {e}; {CHECKPOINT_HELP}")))?;
        Self::from_bytes(&json, path, context)
    }

    /// The tokenizer from the text of a tokenizer.json; `path` names it in errors.
    pub fn from_bytes(json: &[u8], path: &Path, context: usize) -> Result<Self> {
        let inner = tokenizers::Tokenizer::from_bytes(json)
            .map_err(|e| Error::format(path, format!("not a tokenizer.json: {e}; {CHECKPOINT_HELP}")))?;
        let id = |t: &str| {
            inner.token_to_id(t).ok_or_else(|| Error::format(path, format!("the tokenizer has no {t} token")))
        };
        let (start, end) = (id("<|startoftext|>")?, id("<|endoftext|>")?);
        if context < 2 {
            return Err(Error::invalid("context", "at least 2 tokens (start and end)"));
        }
        Ok(ClipTokenizer { inner, context, start, end, file: path.to_path_buf() })
    }

    /// Token ids of `text`, exactly `context` long.
    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        let enc = self
            .inner
            .encode(text, true)
            .map_err(|e| Error::format(&self.file, format!("tokenising {text:?}: {e}")))?;
        let mut ids: Vec<u32> = enc.get_ids().to_vec();
        if ids.first() != Some(&self.start) {
            ids.insert(0, self.start);
        }
        if ids.last() != Some(&self.end) {
            ids.push(self.end);
        }
        if ids.len() > self.context {
            ids.truncate(self.context - 1);
            ids.push(self.end);
        }
        ids.resize(self.context, self.end);
        Ok(ids)
    }

    /// The underlying tokenizer (tests compare against it).
    pub fn inner(&self) -> &tokenizers::Tokenizer {
        &self.inner
    }
}

/// A CLIP tokenizer.json (the layout of Hugging Face's CLIP tokenizers, as
/// assets/tokenizer/tiny_clip_tokenizer.json has it) whose BPE is learnt from `texts` by the
/// `tokenizers` crate's trainer, at most `vocab_size` tokens. The vocabulary is laid out as
/// CLIP's: the 256 byte symbols, the same with "</w>", the merges' tokens in merge order, then
/// `<|startoftext|>` and `<|endoftext|>` last (the text tower pools at the largest id).
pub fn train_bpe<I, S>(texts: I, vocab_size: usize) -> Result<String>
where
    I: Iterator<Item = S> + Send,
    S: AsRef<str> + Send,
{
    use tokenizers::models::bpe::BpeTrainer;
    use tokenizers::models::TrainerWrapper;
    use tokenizers::pre_tokenizers::byte_level::ByteLevel;
    let bad = |m: String| Error::invalid("tokenizer", m);
    if vocab_size < 514 {
        return Err(bad(format!(
            "a vocabulary of {vocab_size} cannot hold the 512 byte symbols and two special tokens"
        )));
    }
    let template: &[u8] = include_bytes!("../../../assets/tokenizer/tiny_clip_tokenizer.json");
    let mut tok = tokenizers::Tokenizer::from_bytes(template).map_err(|e| bad(e.to_string()))?;
    let mut trainer: TrainerWrapper = BpeTrainer::builder()
        .vocab_size(vocab_size - 2)
        .min_frequency(2)
        .initial_alphabet(ByteLevel::alphabet().into_iter().collect())
        .end_of_word_suffix("</w>".to_string())
        .show_progress(false)
        .build()
        .into();
    tok.train(&mut trainer, texts).map_err(|e| bad(format!("training the BPE: {e}")))?;
    let trained: serde_json::Value =
        serde_json::from_str(&tok.to_string(false).map_err(|e| bad(e.to_string()))?).map_err(|e| bad(e.to_string()))?;
    let merges: Vec<(String, String)> = trained["model"]["merges"]
        .as_array()
        .ok_or_else(|| bad("the trained model has no merges".into()))?
        .iter()
        .filter_map(|m| match m {
            serde_json::Value::String(s) => s.split_once(' ').map(|(a, b)| (a.to_string(), b.to_string())),
            serde_json::Value::Array(p) => Some((p.first()?.as_str()?.to_string(), p.get(1)?.as_str()?.to_string())),
            _ => None,
        })
        .collect();
    let mut out: serde_json::Value = serde_json::from_slice(template).map_err(|e| bad(e.to_string()))?;
    let bytes: Vec<char> = {
        // the byte symbols in the order of the template's first 256 ids
        let v = out["model"]["vocab"].as_object().ok_or_else(|| bad("template vocab".into()))?;
        let mut b: Vec<(u64, char)> = v
            .iter()
            .filter_map(|(k, id)| Some((id.as_u64()?, k.chars().next()?)))
            .filter(|(id, _)| *id < 256)
            .collect();
        b.sort();
        b.into_iter().map(|(_, c)| c).collect()
    };
    let mut vocab = serde_json::Map::new();
    let add = |t: String, vocab: &mut serde_json::Map<String, serde_json::Value>| {
        if !vocab.contains_key(&t) {
            let id = vocab.len();
            vocab.insert(t, id.into());
        }
    };
    for suffix in ["", "</w>"] {
        for c in &bytes {
            add(format!("{c}{suffix}"), &mut vocab);
        }
    }
    for (a, b) in &merges {
        add(format!("{a}{b}"), &mut vocab);
    }
    let (start, end) = (vocab.len(), vocab.len() + 1);
    add("<|startoftext|>".into(), &mut vocab);
    add("<|endoftext|>".into(), &mut vocab);
    out["model"]["vocab"] = serde_json::Value::Object(vocab);
    out["model"]["merges"] = merges.iter().map(|(a, b)| serde_json::Value::from(format!("{a} {b}"))).collect();
    for t in out["added_tokens"].as_array_mut().ok_or_else(|| bad("template added_tokens".into()))? {
        let id = if t["content"] == "<|startoftext|>" { start } else { end };
        t["id"] = id.into();
    }
    out["post_processor"]["cls"][1] = start.into();
    out["post_processor"]["sep"][1] = end.into();
    let text = serde_json::to_string(&out).map_err(|e| bad(e.to_string()))?;
    // it must load as the loader reads it
    ClipTokenizer::from_bytes(text.as_bytes(), Path::new("trained tokenizer.json"), 8)?;
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bpe_learnt_from_captions_loads_as_clip_s_and_keeps_whole_words() {
        let captions = [
            "a burning building",
            "an aerial photo of a burning building",
            "trees next to a road",
            "a parking lot full of cars",
            "an aerial photo of trees",
        ];
        let texts = captions.iter().cycle().take(200);
        let json = train_bpe(texts, 700).unwrap();
        let tok = ClipTokenizer::from_bytes(json.as_bytes(), Path::new("t.json"), 16).unwrap();
        let n = tok.inner().get_vocab_size(true) as u32;
        assert_eq!((tok.start, tok.end), (n - 2, n - 1), "the special tokens come last");
        // frequent words became single tokens: start, a, burning, building, end, padding
        let ids = tok.encode("A burning   building").unwrap();
        assert_eq!(ids[0], tok.start);
        assert_eq!(ids[4], tok.end, "{ids:?}");
        let words: Vec<String> = ids[1..4].iter().map(|&i| tok.inner().id_to_token(i).unwrap()).collect();
        assert_eq!(words, ["a</w>", "burning</w>", "building</w>"]);
        // an unseen word still tokenises, byte by byte at worst
        let ids = tok.encode("xylophone").unwrap();
        assert!(ids.iter().skip(1).take_while(|&&i| i != tok.end).count() >= 2);
        assert!(train_bpe(captions.iter(), 100).is_err());
    }
}
