//! Rust wrappers of the WGSL kernels (shaders/*.wgsl).

pub mod clip;
pub mod nn;
pub mod unet;
pub mod visibility;
pub mod winograd;
