//! What each command does, between the CLI (which parses, checks flags and prints) and the
//! stages of the library. Functions here take library values and return reports.

pub mod belief;
pub mod benchmark;
pub mod clip_dataset;
pub mod dataset;
pub mod demo;
pub mod denoise;
pub mod plan;
pub mod run;
pub mod score;
pub mod simulate;
pub mod train;
pub mod train_clip;
pub mod world;
