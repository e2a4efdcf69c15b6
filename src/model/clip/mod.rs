//! CLIP (the Hugging Face layout): configuration, weights and tokenizer, the GPU towers and
//! the candle reference.

pub mod candle;
mod config;
pub mod gpu;
mod paths;
mod tokenizer;
pub mod trainable;

pub use config::*;
pub use gpu::GpuClip;
pub use paths::{ClipPaths, LayerPaths, TowerPaths};
pub use tokenizer::{pooled_position, train_bpe, ClipTokenizer};
