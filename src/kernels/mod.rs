//! Rust wrappers of the WGSL kernels (shaders/*.wgsl).

pub mod nn;
pub mod unet;
pub mod visibility;
