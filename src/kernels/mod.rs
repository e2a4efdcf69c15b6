//! Rust wrappers of the WGSL kernels (shaders/*.wgsl).

pub mod visibility;
