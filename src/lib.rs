//! diffippo-gpu: the DIFF-IPPO drone search pipeline on wgpu with hand-written WGSL
//! compute shaders. See README.md for the commands and ../DESIGN.md for conventions.

// Kernel-recording and benchmark functions take many plain parameters, and a few GPU
// pipelines have long types; both read better as they are than wrapped in one-off structs.
#![allow(clippy::too_many_arguments, clippy::type_complexity)]

pub mod app;
pub mod belief;
pub mod bench;
pub mod cli;
pub mod dataset;
pub mod error;
pub mod eval;
pub mod export;
pub mod geo;
pub mod gpu;
pub mod io;
pub mod kernels;
pub mod limits;
pub mod map;
pub mod model;
pub mod named;
pub mod planner;
pub mod progress;
pub mod reference;
pub mod render;
pub mod seeds;
pub mod sensor;
pub mod sim;
pub mod train;
pub mod trajectory;
pub mod units;
pub mod world;

pub use error::{Error, Result};
