//! GPU plumbing: adapter choice, device with error capture, buffers and readback.

mod buffers;
mod context;

pub use buffers::{read_buffer, storage_buffer, uniform_buffer};
pub use context::{
    adapter_report, default_llvmpipe_threads, AdapterReport, GpuContext, ADAPTER_ENV, LLVMPIPE_THREADS_ENV,
};

/// Every composed shader (build.rs output), by kernel name.
pub mod shaders {
    include!(concat!(env!("OUT_DIR"), "/shaders.rs"));

    /// The shaders' top-level `u32` constants, one module per shader file (build.rs output):
    /// the host sizes its dispatches from these rather than from copies.
    pub mod consts {
        include!(concat!(env!("OUT_DIR"), "/shader_consts.rs"));
    }

    /// The composed source of kernel `name`; panics only on a programming error
    /// (a name that has no file in shaders/), which tests cover.
    pub fn source(name: &str) -> &'static str {
        SHADERS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, s)| *s)
            .unwrap_or_else(|| panic!("no shader named {name} in shaders/"))
    }
}
