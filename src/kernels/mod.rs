//! Rust wrappers of the WGSL kernels (shaders/*.wgsl): the visibility model and the neural
//! network layers with their builder.

pub mod nn;
pub mod visibility;
