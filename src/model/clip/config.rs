//! CLIP checkpoints laid out like Hugging Face's `openai/clip-vit-base-patch32`: config.json
//! (CLIPConfig with text_config / vision_config; absent fields take transformers' defaults),
//! model.safetensors (CLIPModel tensor names, f32/f16/bf16) and tokenizer.json.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::{Error, Result};
use crate::model::tensors::Tensor;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Act {
    QuickGelu,
    Gelu,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(default)]
pub struct TextConfig {
    pub vocab_size: usize,
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub max_position_embeddings: usize,
    pub hidden_act: Act,
    pub layer_norm_eps: f64,
}

impl Default for TextConfig {
    fn default() -> Self {
        TextConfig {
            vocab_size: 49408,
            hidden_size: 512,
            intermediate_size: 2048,
            num_hidden_layers: 12,
            num_attention_heads: 8,
            max_position_embeddings: 77,
            hidden_act: Act::QuickGelu,
            layer_norm_eps: 1e-5,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(default)]
pub struct VisionConfig {
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub num_channels: usize,
    pub image_size: usize,
    pub patch_size: usize,
    pub hidden_act: Act,
    pub layer_norm_eps: f64,
}

impl Default for VisionConfig {
    fn default() -> Self {
        VisionConfig {
            hidden_size: 768,
            intermediate_size: 3072,
            num_hidden_layers: 12,
            num_attention_heads: 12,
            num_channels: 3,
            image_size: 224,
            patch_size: 32,
            hidden_act: Act::QuickGelu,
            layer_norm_eps: 1e-5,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(default)]
pub struct ClipConfig {
    pub text_config: TextConfig,
    pub vision_config: VisionConfig,
    pub projection_dim: usize,
    pub logit_scale_init_value: f64,
}

impl Default for ClipConfig {
    fn default() -> Self {
        ClipConfig {
            text_config: TextConfig::default(),
            vision_config: VisionConfig::default(),
            projection_dim: 512,
            logit_scale_init_value: 2.6592,
        }
    }
}

impl ClipConfig {
    pub fn validate(&self, file: &str) -> Result<()> {
        let (t, v) = (&self.text_config, &self.vision_config);
        let bad = |m: String| Err(Error::format(file, m));
        for (what, d, h) in
            [("text", t.hidden_size, t.num_attention_heads), ("vision", v.hidden_size, v.num_attention_heads)]
        {
            if d == 0 || h == 0 || d % h != 0 {
                return bad(format!("{what}_config: hidden_size {d} is not a multiple of num_attention_heads {h}"));
            }
            if d / h > 128 {
                return bad(format!("{what}_config: head size {} is above the kernels' 128", d / h));
            }
        }
        if v.patch_size == 0 || v.image_size % v.patch_size != 0 {
            return bad(format!(
                "vision_config: image_size {} is not a multiple of patch_size {}",
                v.image_size, v.patch_size
            ));
        }
        if t.max_position_embeddings == 0 || t.vocab_size == 0 || self.projection_dim == 0 || v.num_channels == 0 {
            return bad("sizes must be positive".into());
        }
        Ok(())
    }

    pub fn num_patches(&self) -> usize {
        (self.vision_config.image_size / self.vision_config.patch_size).pow(2)
    }

    /// Every tensor of CLIPModel with its shape (the `position_ids` buffers are optional).
    pub fn tensors(&self) -> Vec<(String, Vec<usize>)> {
        super::ClipPaths::new(self).tensors(self)
    }
}

/// Where the shipped CLIP lies in the repository (its model card is MODEL_CARD.md there, its
/// sha256 in weights/manifest.json).
pub const SHIPPED_DIR: &str = "weights/clip-aerial";

/// The shipped CLIP's files, as the binary embeds them.
pub static SHIPPED_CONFIG: &[u8] = include_bytes!("../../../weights/clip-aerial/config.json");
pub static SHIPPED_SAFETENSORS: &[u8] = include_bytes!("../../../weights/clip-aerial/model.safetensors");
pub static SHIPPED_TOKENIZER: &[u8] = include_bytes!("../../../weights/clip-aerial/tokenizer.json");

/// A CLIP checkpoint: its configuration and every tensor as f32.
#[derive(Debug, Clone)]
pub struct ClipWeights {
    pub config: ClipConfig,
    pub tensors: BTreeMap<String, Tensor>,
    pub dir: PathBuf,
}

/// Where to get a checkpoint, for errors about a missing or incomplete `--clip` directory.
pub const CHECKPOINT_HELP: &str = "a CLIP checkpoint is a directory laid out like Hugging Face's \
    openai/clip-vit-base-patch32: config.json, model.safetensors and tokenizer.json (download them \
    from https://huggingface.co/openai/clip-vit-base-patch32 on a machine with internet access, or \
    save any transformers CLIPModel with save_pretrained(safe_serialization=True) plus its \
    CLIPProcessor's tokenizer); without --clip the shipped weights/clip-aerial is used";

impl ClipWeights {
    /// Reads config.json and model.safetensors from `dir`, checking every tensor.
    pub fn load(dir: &Path) -> Result<Self> {
        let cfg_path = dir.join("config.json");
        let text = std::fs::read(&cfg_path)
            .map_err(|e| Error::format(&cfg_path, format!("cannot read the CLIP config ({e}); {CHECKPOINT_HELP}")))?;
        let st_path = dir.join("model.safetensors");
        let bytes = std::fs::read(&st_path)
            .map_err(|e| Error::format(&st_path, format!("cannot read the CLIP weights ({e}); {CHECKPOINT_HELP}")))?;
        Self::from_bytes(&text, &bytes, dir)
    }

    /// The checkpoint of config.json bytes `config_json` and model.safetensors bytes
    /// `safetensors`, as if read from `dir` (for errors).
    pub fn from_bytes(config_json: &[u8], safetensors: &[u8], dir: &Path) -> Result<Self> {
        let cfg_path = dir.join("config.json");
        let config: ClipConfig = serde_json::from_slice(config_json)
            .map_err(|e| Error::format(&cfg_path, format!("not a CLIPConfig: {e}")))?;
        config.validate(&cfg_path.display().to_string())?;
        let file = dir.join("model.safetensors").display().to_string();
        let raw = crate::model::tensors::read_tensors(safetensors, &file)?;
        let mut tensors = BTreeMap::new();
        for (name, shape) in config.tensors() {
            let t = raw
                .get(&name)
                .ok_or_else(|| Error::format(&file, format!("tensor {name} is missing (expected shape {shape:?})")))?;
            let ok = t.shape == shape || (shape.is_empty() && t.data.len() == 1);
            if !ok {
                return Err(Error::format(
                    &file,
                    format!("tensor {name} has shape {:?}, config.json needs {shape:?}", t.shape),
                ));
            }
            if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
                return Err(Error::format(&file, format!("tensor {name} has a non-finite value at index {i}")));
            }
            tensors.insert(name, t.clone());
        }
        Ok(ClipWeights { config, tensors, dir: dir.to_path_buf() })
    }

    /// The shipped CLIP (weights/clip-aerial, embedded in the binary).
    pub fn shipped() -> Result<Self> {
        Self::from_bytes(SHIPPED_CONFIG, SHIPPED_SAFETENSORS, Path::new(SHIPPED_DIR))
    }

    pub fn get(&self, name: &str) -> &Tensor {
        self.tensors.get(name).unwrap_or_else(|| panic!("CLIP weights lack {name} (checked at load)"))
    }
}

impl ClipWeights {
    /// Seeded random weights for `config` (PyTorch-like scales; norms near 1), for tests and
    /// benchmarks before the project ships a trained CLIP.
    pub fn random(config: ClipConfig, seed: u64) -> Result<Self> {
        use rand::{Rng, SeedableRng};
        config.validate("random CLIP")?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut tensors = BTreeMap::new();
        for (name, shape) in config.tensors() {
            let n: usize = shape.iter().product::<usize>().max(1);
            let norm = name.contains("norm") || name.contains("layrnorm");
            let data: Vec<f32> = if name == "logit_scale" {
                vec![config.logit_scale_init_value as f32]
            } else if norm {
                let base = if name.ends_with(".weight") { 1.0 } else { 0.0 };
                (0..n).map(|_| base + rng.random_range(-0.1f32..0.1)).collect()
            } else {
                let fan_in = if shape.len() >= 2 { shape[1..].iter().product::<usize>() } else { 16 };
                let b = if name.contains("embedding") { 0.5 } else { 1.0 / (fan_in as f32).sqrt() };
                (0..n).map(|_| rng.random_range(-b..b)).collect()
            };
            tensors.insert(name, Tensor { shape, data });
        }
        Ok(ClipWeights { config, tensors, dir: PathBuf::new() })
    }

    /// Writes config.json and model.safetensors (f32) into `dir`.
    pub fn save(&self, dir: &Path, config_json: &serde_json::Value) -> Result<()> {
        self.save_as(dir, config_json, false)
    }

    /// Writes config.json and model.safetensors, in f16 where `f16`, into `dir`.
    pub fn save_as(&self, dir: &Path, config_json: &serde_json::Value, f16: bool) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let dtype = if f16 { safetensors::Dtype::F16 } else { safetensors::Dtype::F32 };
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(n, t)| {
                let b = if f16 {
                    t.data.iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect()
                } else {
                    t.data.iter().flat_map(|v| v.to_le_bytes()).collect()
                };
                (n.clone(), t.shape.clone(), b)
            })
            .collect();
        let views: Vec<(String, safetensors::tensor::TensorView)> = bytes
            .iter()
            .map(|(n, s, b)| {
                (n.clone(), safetensors::tensor::TensorView::new(dtype, s.clone(), b).expect("sizes agree"))
            })
            .collect();
        let st = safetensors::serialize(views, None).map_err(|e| Error::invalid("CLIP weights", e.to_string()))?;
        crate::io::atomic_write(&dir.join("model.safetensors"), |w| w.write_all(&st))?;
        let cfg = serde_json::to_string_pretty(config_json).expect("json");
        crate::io::atomic_write(&dir.join("config.json"), |w| w.write_all(cfg.as_bytes()))
    }
}
