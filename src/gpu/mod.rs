//! GPU plumbing: adapter choice, device with error capture, buffers and readback.

mod buffers;
mod context;
mod engine;
mod family;

pub use buffers::{download, read_buffer, scratch, storage_buffer, uniform_buffer, upload};
pub use context::{
    adapter_report, compile, default_llvmpipe_threads, default_runtime_dir, AdapterReport, GpuContext, ADAPTER_ENV,
    LLVMPIPE_THREADS_ENV,
};
pub use engine::{Engine, KernelSet, LazyEngine};
pub use family::{workgroups, Dispatch, Family};

/// Every composed shader (build.rs output), by kernel name.
pub mod shaders {
    include!(concat!(env!("OUT_DIR"), "/shaders.rs"));

    /// The shaders' top-level `u32` constants, one module per shader file (build.rs output):
    /// the host sizes its dispatches from these rather than from copies.
    pub mod consts {
        include!(concat!(env!("OUT_DIR"), "/shader_consts.rs"));
    }

    /// The size in bytes of every named struct of the shaders (build.rs output, from naga's
    /// layout): each `#[repr(C)]` parameter struct of the host is tested against its twin.
    pub mod struct_sizes {
        include!(concat!(env!("OUT_DIR"), "/struct_sizes.rs"));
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
