//! CPU twins (f64) of the math kernels, for tests and the CPU baseline of benchmarks.

pub mod visibility;
