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
