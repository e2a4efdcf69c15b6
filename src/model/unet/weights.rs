//! The UNet's weights: safetensors in (f32, f16 or bf16, names = PyTorch module paths, config
//! in the metadata) and out, checked tensor by tensor against the configuration; and
//! seeded random weights for benchmarks and tests.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::{Dtype, SafeTensors};

use super::config::UnetConfig;
use crate::error::{Error, Result};
use crate::model::tensors::{read_tensors, Tensor};

/// A complete, shape-checked set of weights for `config`.
#[derive(Debug, Clone)]
pub struct Weights {
    pub config: UnetConfig,
    pub tensors: BTreeMap<String, Tensor>,
}

/// Where the shipped planner lies in the repository.
pub const SHIPPED_FILE: &str = "weights/planner-small.safetensors";

/// The shipped planner's bytes, as the binary embeds them.
pub static SHIPPED_BYTES: &[u8] = include_bytes!("../../../weights/planner-small.safetensors");

impl Weights {
    /// The tensor `name`; every name of `config.tensors()` exists once `check` passed.
    pub fn get(&self, name: &str) -> &Tensor {
        self.tensors.get(name).unwrap_or_else(|| panic!("weights lack {name} (checked at load)"))
    }

    pub fn has(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    pub fn n_params(&self) -> usize {
        self.tensors.values().map(|t| t.data.len()).sum()
    }

    /// Every expected tensor present with its shape, nothing extra, everything finite.
    fn check(&self, file: &str) -> Result<()> {
        let spec = self.config.tensors()?;
        let expected: HashMap<&str, &[usize]> = spec.iter().map(|s| (s.name.as_str(), s.shape.as_slice())).collect();
        for s in &spec {
            match self.tensors.get(&s.name) {
                None => {
                    return Err(Error::format(
                        file,
                        format!("tensor {} is missing (expected shape {:?})", s.name, s.shape),
                    ))
                }
                Some(t) if t.shape != s.shape => {
                    return Err(Error::format(
                        file,
                        format!("tensor {} has shape {:?}, the configuration needs {:?}", s.name, t.shape, s.shape),
                    ))
                }
                Some(t) => {
                    if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
                        return Err(Error::format(
                            file,
                            format!("tensor {} has a non-finite value at index {i}", s.name),
                        ));
                    }
                }
            }
        }
        if let Some(extra) = self.tensors.keys().find(|k| !expected.contains_key(k.as_str())) {
            return Err(Error::format(file, format!("tensor {extra} is not part of the network")));
        }
        Ok(())
    }

    /// The shipped planner (weights/planner-small.safetensors, embedded in the binary; its
    /// model card is weights/MODEL_CARD.md and its sha256 is in weights/manifest.json).
    pub fn shipped() -> Result<Self> {
        Self::from_bytes(SHIPPED_BYTES, SHIPPED_FILE)
    }

    /// Loads `path`; the configuration comes from its metadata (defaults where absent).
    pub fn load(path: &Path) -> Result<Self> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::from_bytes(&bytes, &file)
    }

    pub fn from_bytes(bytes: &[u8], file: &str) -> Result<Self> {
        let (_, meta) = SafeTensors::read_metadata(bytes)
            .map_err(|e| Error::format(file, format!("not a safetensors file: {e}")))?;
        let config = UnetConfig::from_metadata(&meta.metadata().clone().unwrap_or_default(), file)?;
        let tensors = read_tensors(bytes, file)?;
        let w = Weights { config, tensors };
        w.check(file)?;
        Ok(w)
    }

    /// Serialises to safetensors bytes with the configuration as metadata, in f32 or f16.
    pub fn to_bytes(&self, f16: bool) -> Result<Vec<u8>> {
        let bufs: Vec<(String, Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(n, t)| {
                let bytes = if f16 {
                    t.data.iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect()
                } else {
                    t.data.iter().flat_map(|v| v.to_le_bytes()).collect()
                };
                (n.clone(), t.shape.clone(), bytes)
            })
            .collect();
        let dtype = if f16 { Dtype::F16 } else { Dtype::F32 };
        let views: Vec<(String, safetensors::tensor::TensorView)> = bufs
            .iter()
            .map(|(n, s, b)| {
                (n.clone(), safetensors::tensor::TensorView::new(dtype, s.clone(), b).expect("sizes agree"))
            })
            .collect();
        safetensors::serialize(views, Some(self.config.to_metadata()))
            .map_err(|e| Error::invalid("weights", format!("serialising safetensors: {e}")))
    }

    /// Seeded random weights: PyTorch's default initialisation (uniform in +-1/sqrt(fan_in)),
    /// norm scales 1 + U(-0.1, 0.1) and shifts U(-0.1, 0.1) so tests see non-trivial norms.
    pub fn random(config: &UnetConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut tensors = BTreeMap::new();
        let spec = config.tensors()?;
        for s in &spec {
            let n: usize = s.shape.iter().product();
            let norm = s.name.ends_with(".g") || s.name.contains("block.2.") || s.name.ends_with(".b");
            let data: Vec<f32> = if norm {
                let scale = s.name.ends_with(".g") || s.name.ends_with("block.2.weight");
                (0..n).map(|_| if scale { 1.0 } else { 0.0 } + rng.random_range(-0.1f32..0.1)).collect()
            } else {
                // fan_in of the weight this tensor belongs to (a bias shares its weight's)
                let wname = s.name.replace(".bias", ".weight");
                let ws = spec.iter().find(|x| x.name == wname).map(|x| &x.shape).unwrap_or(&s.shape);
                // (ConvTranspose1d's (in, out, k) gives PyTorch's fan_in out * k the same way)
                let fan_in: usize = ws[1..].iter().product::<usize>().max(1);
                let b = 1.0 / (fan_in as f32).sqrt();
                (0..n).map(|_| rng.random_range(-b..b)).collect()
            };
            tensors.insert(s.name.clone(), Tensor { shape: s.shape.clone(), data });
        }
        let w = Weights { config: config.clone(), tensors };
        w.check("random weights")?;
        Ok(w)
    }
}
