//! The diffusion planner: the authors' ConditionalTemporalUnet (config, weights), its noise
//! schedule and samplers, and coverage guidance through the GPU visibility gradient.

mod config;
pub mod sampler;
pub mod schedule;
mod weights;

pub use config::{TensorSpec, UnetConfig};
pub use sampler::{GpuSampler, PlanTiming, SampleOpts};
pub use schedule::{Sampler, Schedule, StepCoefs};
pub use weights::{Tensor, Weights};
