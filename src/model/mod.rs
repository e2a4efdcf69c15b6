//! The networks: each model's configuration, weights, GPU network (on the layer builder
//! of [`crate::kernels::nn`]) and candle network (the reference the GPU one is tested
//! against, and the network training builds on).

pub mod clip;
pub mod tensors;
pub mod unet;
