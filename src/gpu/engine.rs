//! The engine: one GPU context and the kernel sets built on it, each compiled the first time
//! something asks for it and shared from then on. Every stage takes an `&Engine`, so one
//! run opens one device however many stages it passes through.

use std::any::{Any, TypeId};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::GpuContext;
use crate::error::{Error, Result};

/// A family of kernels (pipelines and their layouts) built once per device.
pub trait KernelSet: Sized + Send + Sync + 'static {
    /// Choices fixed when the set is built (e.g. which GEMM path); `Default` is the
    /// adapter's best.
    type Options: Clone + Default + Send + Sync + 'static;

    fn build(ctx: &GpuContext, options: &Self::Options) -> Result<Self>;
}

type Shared = Arc<dyn Any + Send + Sync>;

pub struct Engine {
    pub ctx: GpuContext,
    sets: Mutex<HashMap<TypeId, Shared>>,
    options: HashMap<TypeId, Shared>,
}

impl Engine {
    /// Opens the best adapter, or the one whose name contains `adapter`.
    pub fn new(adapter: Option<&str>) -> Result<Self> {
        Ok(Self::from_context(GpuContext::new(adapter)?))
    }

    pub fn from_context(ctx: GpuContext) -> Self {
        Engine { ctx, sets: Mutex::new(HashMap::new()), options: HashMap::new() }
    }

    /// An engine on a second device of the same adapter, with the same kernel options (its
    /// kernels are built anew on first use).
    pub fn sibling(&self) -> Result<Self> {
        Ok(Engine { ctx: self.ctx.sibling()?, sets: Mutex::new(HashMap::new()), options: self.options.clone() })
    }

    /// Builds kernel set `K` with `options` instead of its defaults, when it is first asked for.
    pub fn with_options<K: KernelSet>(mut self, options: K::Options) -> Self {
        self.options.insert(TypeId::of::<K>(), Arc::new(options));
        self
    }

    /// The options kernel set `K` is (or will be) built with.
    pub fn options<K: KernelSet>(&self) -> K::Options {
        self.options.get(&TypeId::of::<K>()).and_then(|o| o.downcast_ref::<K::Options>()).cloned().unwrap_or_default()
    }

    /// Kernel set `K`, built on first use.
    pub fn kernels<K: KernelSet>(&self) -> Result<Arc<K>> {
        let mut sets = self.sets.lock().map_err(|_| Error::Gpu("engine lock poisoned".into()))?;
        if let Some(k) = sets.get(&TypeId::of::<K>()) {
            return Ok(k.clone().downcast::<K>().expect("stored under its own type"));
        }
        let k = Arc::new(K::build(&self.ctx, &self.options::<K>())?);
        sets.insert(TypeId::of::<K>(), k.clone());
        Ok(k)
    }

    pub fn adapter_label(&self) -> String {
        self.ctx.adapter_label()
    }
}

/// An engine opened the first time a command needs the GPU: commands that run on the CPU
/// twin, or fail on their input first, never open a device.
pub struct LazyEngine {
    open: Box<dyn Fn() -> Result<Engine> + Send + Sync>,
    engine: std::sync::OnceLock<Arc<Engine>>,
    /// Whether an adapter was asked for by name (then a missing one is never worked around).
    pub named: bool,
}

impl LazyEngine {
    pub fn new(named: bool, open: impl Fn() -> Result<Engine> + Send + Sync + 'static) -> Self {
        LazyEngine { open: Box::new(open), engine: std::sync::OnceLock::new(), named }
    }

    pub fn get(&self) -> Result<Arc<Engine>> {
        if let Some(e) = self.engine.get() {
            return Ok(e.clone());
        }
        let e = Arc::new((self.open)()?);
        Ok(self.engine.get_or_init(|| e).clone())
    }
}
