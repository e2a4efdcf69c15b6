//! One network evaluation on a given sample: the check of a converted checkpoint against
//! its PyTorch source.

use std::path::Path;

use crate::error::{Error, Result};
use crate::gpu::Engine;
use crate::kernels::nn::NnKernels;
use crate::map::BeliefMap;
use crate::model::unet::{GpuUnet, Weights};

/// The predicted noise (B, T, C) of the sample in `sample` (.npy) at diffusion step `step`,
/// written to `out`; returns its shape.
pub fn denoise(
    engine: &Engine,
    weights: &Weights,
    belief: &BeliefMap,
    sample: &Path,
    step: usize,
    out: &Path,
) -> Result<Vec<usize>> {
    let (shape, x) = crate::io::npy::read_npy(sample, "sample")?;
    let c = weights.config.transition_dim;
    if shape.len() != 3 || shape[2] != c || shape[0] == 0 || shape[1] == 0 {
        return Err(Error::format(sample, format!("sample must have shape (B, T, {c}), found {shape:?}")));
    }
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(Error::format(sample, format!("non-finite value at flat index {i}")));
    }
    let div = 1usize << weights.config.n_down();
    if shape[1] % div != 0 {
        return Err(Error::format(sample, format!("T = {} is not a multiple of {div}", shape[1])));
    }
    if step >= weights.config.n_timesteps {
        return Err(Error::invalid(
            "step",
            format!("{step} is beyond the {} training steps", weights.config.n_timesteps),
        ));
    }
    let ctx = &engine.ctx;
    let kernels = engine.kernels::<NnKernels>()?;
    let net = GpuUnet::new(ctx, &kernels, weights, shape[0], shape[1], belief.height, belief.width)
        .map_err(|e| Error::format(sample, e.to_string()))?;
    net.set_belief(ctx, &kernels, &belief.weights())?;
    let eps = net.denoise(ctx, &kernels, &x, step)?;
    let dims: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    crate::io::npy::write_npy_f32(out, &dims, &eps)?;
    Ok(shape)
}
