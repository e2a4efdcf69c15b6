//! The library's error type. The binary maps each kind to its own exit code.

use std::path::PathBuf;

/// Everything the library reports to a caller.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// No GPU adapter at all (not even a software one).
    #[error(
        "no GPU adapter found (Vulkan, Metal, DX12 or GL). On a machine without a GPU install a \
         software Vulkan driver: `apt-get install mesa-vulkan-drivers` (Debian/Ubuntu) provides lavapipe"
    )]
    NoAdapter,
    /// `--adapter` / `DIFFIPPO_ADAPTER` matched nothing.
    #[error("no adapter matches {wanted:?}; available: {available}")]
    AdapterNotFound { wanted: String, available: String },
    /// The GPU reported a validation error, ran out of memory or was lost.
    #[error("GPU error: {0}")]
    Gpu(String),
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file was read but its content is unusable.
    #[error("{}: {msg}", path.display())]
    Format { path: PathBuf, msg: String },
    /// A flag or argument is out of range.
    #[error("{what}: {msg}")]
    Invalid { what: String, msg: String },
}

impl Error {
    pub fn format(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Error::Format { path: path.into(), msg: msg.into() }
    }
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
    pub fn invalid(what: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Invalid { what: what.into(), msg: msg.into() }
    }

    /// Process exit code for this error: 2 bad input, 3 no adapter, 4 GPU failure.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::NoAdapter => 3,
            Error::AdapterNotFound { .. } => 3,
            Error::Gpu(_) => 4,
            Error::Io { .. } | Error::Format { .. } | Error::Invalid { .. } => 2,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
