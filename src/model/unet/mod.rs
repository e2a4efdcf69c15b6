//! The authors' ConditionalTemporalUnet (DESIGN.md "The diffusion network"): its
//! hyper-parameters and tensor list, weights, the GPU network and the candle network.

pub mod candle;
mod config;
pub mod fused;
pub mod gpu;
pub mod im2col;
pub mod pose;
mod weights;

pub use config::{TensorSpec, UnetConfig};
pub use gpu::GpuUnet;
pub use weights::{Weights, SHIPPED_BYTES, SHIPPED_FILE};
