//! Named f32 tensors read from safetensors (f32, f16 or bf16 on disk), shared by every
//! model's weight loader.

use std::collections::BTreeMap;

use safetensors::{Dtype, SafeTensors};

use crate::error::{Error, Result};

/// One tensor, f32, row-major (PyTorch's contiguous layout).
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Every tensor of a safetensors file as f32 (from f32, f16 or bf16), by name.
pub fn read_tensors(bytes: &[u8], file: &str) -> Result<BTreeMap<String, Tensor>> {
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| Error::format(file, format!("not a safetensors file: {e}")))?;
    let mut tensors = BTreeMap::new();
    for (name, view) in st.tensors() {
        let raw = view.data();
        let data: Vec<f32> = match view.dtype() {
            Dtype::F32 => raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            Dtype::F16 => raw.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
            Dtype::BF16 => raw.chunks_exact(2).map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
            d => return Err(Error::format(file, format!("tensor {name} has dtype {d:?}; f32, f16 or bf16 expected"))),
        };
        tensors.insert(name, Tensor { shape: view.shape().to_vec(), data });
    }
    Ok(tensors)
}
