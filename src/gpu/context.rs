//! Adapter ranking and device creation. Errors the GPU raises (validation, out of memory,
//! device loss) are captured and returned as [`Error::Gpu`], never left to wgpu's default
//! handler, which panics.

use std::sync::{Arc, Mutex};

use serde::Serialize;

use crate::error::{Error, Result};

/// Environment variable that chooses an adapter by (case-insensitive) name substring.
pub const ADAPTER_ENV: &str = "DIFFIPPO_ADAPTER";

/// Mesa's variable for llvmpipe's (lavapipe's) worker threads.
pub const LLVMPIPE_THREADS_ENV: &str = "LP_NUM_THREADS";

/// Gives llvmpipe twice as many worker threads as there are CPUs, unless `LP_NUM_THREADS` is
/// set already (the user's value wins) or there is only one CPU. llvmpipe's default is one a
/// CPU; the UNet's many small dispatches then leave a core idle at the end of each, and two a
/// CPU make whole diffusion plans about 0.8x as long on a 2-core machine (docs/decisions.md,
/// "GPU engine"). Other drivers ignore the variable. It must be called
/// before any other thread exists and before the first adapter is enumerated (`main` does):
/// setting the environment races with threads that read it.
pub fn default_llvmpipe_threads() {
    if std::env::var_os(LLVMPIPE_THREADS_ENV).is_some() {
        return;
    }
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cpus > 1 {
        std::env::set_var(LLVMPIPE_THREADS_ENV, (2 * cpus).to_string());
    }
}

/// Gives the process a private `XDG_RUNTIME_DIR` (`$TMPDIR/diffippo-gpu-runtime-UID`, mode
/// 0700) when none is set, as on a server or in CI: Mesa's Wayland probe otherwise prints
/// "error: XDG_RUNTIME_DIR is invalid or not set in the environment." twice on every command
/// that opens an adapter, which reads as a failure of a run that succeeded. No display is
/// used; the directory stays empty. Like [`default_llvmpipe_threads`], call it before any
/// other thread exists.
pub fn default_runtime_dir() {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
        if std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|v| !v.is_empty()) {
            return;
        }
        let Ok(uid) = std::fs::metadata("/proc/self").map(|m| m.uid()) else { return };
        let dir = std::env::temp_dir().join(format!("diffippo-gpu-runtime-{uid}"));
        let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
        // only a directory of ours that nobody else can read
        let ours = std::fs::symlink_metadata(&dir)
            .is_ok_and(|m| m.is_dir() && m.uid() == uid && m.permissions().mode() & 0o077 == 0);
        if ours {
            std::env::set_var("XDG_RUNTIME_DIR", &dir);
        }
    }
}

/// A device and queue plus what we learnt about the adapter.
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    /// The adapter the device was opened on ([`GpuContext::sibling`] opens another on it).
    adapter: wgpu::Adapter,
    /// First error captured outside an error scope, or the device-lost reason.
    errors: Arc<Mutex<Option<String>>>,
    /// The first buffer asked for past one binding (label, bytes): made as a placeholder
    /// instead, and reported by [`GpuContext::take_oversize`] / [`GpuContext::check`].
    oversize: Arc<Mutex<Option<(String, u64)>>>,
}

fn rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

fn backend_rank(b: wgpu::Backend) -> u8 {
    match b {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
        _ => 1,
    }
}

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    // GL adapters lack the compute limits we rely on; use them only if asked for via WGPU_BACKEND.
    if std::env::var_os("WGPU_BACKEND").is_none() {
        desc.backends = wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12;
    }
    wgpu::Instance::new(desc)
}

fn all_adapters() -> Vec<wgpu::Adapter> {
    let inst = instance();
    let mut v = pollster::block_on(inst.enumerate_adapters(wgpu::Backends::all()));
    v.sort_by_key(|a| {
        let i = a.get_info();
        (rank(i.device_type), backend_rank(i.backend))
    });
    v
}

/// One adapter as `diffippo-gpu info` reports it.
#[derive(Debug, Clone, Serialize)]
pub struct AdapterReport {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub driver_info: String,
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
    pub max_uniform_buffer_binding_size: u64,
    pub max_storage_buffers_per_shader_stage: u32,
    pub max_compute_workgroup_size_x: u32,
    pub max_compute_invocations_per_workgroup: u32,
    pub max_compute_workgroup_storage_size: u32,
    pub max_compute_workgroups_per_dimension: u32,
    /// Whether this is the adapter `GpuContext::new(None)` would pick.
    pub chosen: bool,
}

/// Two lines: `*` for the chosen one, name, backend, type and driver; then the limits.
impl std::fmt::Display for AdapterReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mark = if self.chosen { "*" } else { " " };
        writeln!(
            f,
            "{mark} {} [{} / {}] driver {} {}",
            self.name, self.backend, self.device_type, self.driver, self.driver_info
        )?;
        write!(
            f,
            "    max storage binding {} MiB, max buffer {} MiB, uniform binding {} KiB, storage buffers/stage {}, \
             workgroup {} (x {}), shared {} KiB, groups/dim {}",
            self.max_storage_buffer_binding_size >> 20,
            self.max_buffer_size >> 20,
            self.max_uniform_buffer_binding_size >> 10,
            self.max_storage_buffers_per_shader_stage,
            self.max_compute_invocations_per_workgroup,
            self.max_compute_workgroup_size_x,
            self.max_compute_workgroup_storage_size >> 10,
            self.max_compute_workgroups_per_dimension
        )
    }
}

/// Every adapter, best first, with the limits that matter for our kernels.
pub fn adapter_report(wanted: Option<&str>) -> Vec<AdapterReport> {
    let adapters = all_adapters();
    let chosen = pick(&adapters, wanted).ok();
    adapters
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let info = a.get_info();
            let l = a.limits();
            AdapterReport {
                name: info.name.clone(),
                backend: format!("{:?}", info.backend),
                device_type: format!("{:?}", info.device_type),
                driver: info.driver.clone(),
                driver_info: info.driver_info.clone(),
                max_storage_buffer_binding_size: l.max_storage_buffer_binding_size,
                max_buffer_size: l.max_buffer_size,
                max_uniform_buffer_binding_size: l.max_uniform_buffer_binding_size,
                max_storage_buffers_per_shader_stage: l.max_storage_buffers_per_shader_stage,
                max_compute_workgroup_size_x: l.max_compute_workgroup_size_x,
                max_compute_invocations_per_workgroup: l.max_compute_invocations_per_workgroup,
                max_compute_workgroup_storage_size: l.max_compute_workgroup_storage_size,
                max_compute_workgroups_per_dimension: l.max_compute_workgroups_per_dimension,
                chosen: chosen == Some(i),
            }
        })
        .collect()
}

fn pick(adapters: &[wgpu::Adapter], wanted: Option<&str>) -> Result<usize> {
    if adapters.is_empty() {
        return Err(Error::NoAdapter);
    }
    match wanted {
        None => Ok(0),
        Some(w) => {
            let wl = w.to_lowercase();
            adapters
                .iter()
                .position(|a| {
                    let i = a.get_info();
                    i.name.to_lowercase().contains(&wl) || format!("{:?}", i.backend).to_lowercase() == wl
                })
                .ok_or_else(|| Error::AdapterNotFound {
                    wanted: w.to_string(),
                    available: adapters
                        .iter()
                        .map(|a| {
                            let i = a.get_info();
                            format!("{} ({:?}, {:?})", i.name, i.backend, i.device_type)
                        })
                        .collect::<Vec<_>>()
                        .join(", "),
                })
        }
    }
}

impl GpuContext {
    /// Opens the best adapter, or the one whose name contains `wanted` (the CLI takes it from
    /// `--adapter` or the `DIFFIPPO_ADAPTER` environment variable).
    pub fn new(wanted: Option<&str>) -> Result<Self> {
        let adapters = all_adapters();
        let idx = pick(&adapters, wanted)?;
        Self::open(&adapters[idx])
    }

    /// A second device (and queue) on this context's adapter: work submitted to it runs beside
    /// this one's instead of queueing behind it (lavapipe runs each queue on its own thread).
    pub fn sibling(&self) -> Result<Self> {
        Self::open(&self.adapter)
    }

    fn open(adapter: &wgpu::Adapter) -> Result<Self> {
        let info = adapter.get_info();
        let limits = adapter.limits();
        let desc = wgpu::DeviceDescriptor {
            label: Some("diffippo-gpu"),
            // Subgroups speed up vis_forward where the adapter has them; kernels fall back
            // to portable variants otherwise.
            required_features: adapter.features() & wgpu::Features::SUBGROUP,
            // Ask for everything the adapter offers: binding sizes and storage buffer counts
            // above WebGPU's defaults matter for large maps.
            required_limits: limits.clone(),
            ..Default::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc))
            .map_err(|e| Error::Gpu(format!("cannot open {}: {e}", info.name)))?;
        let errors: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
        let e1 = errors.clone();
        device.on_uncaptured_error(Arc::new(move |err: wgpu::Error| {
            let mut g = e1.lock().unwrap_or_else(|p| p.into_inner());
            if g.is_none() {
                *g = Some(err.to_string());
            }
        }));
        let e2 = errors.clone();
        device.set_device_lost_callback(move |reason, msg| {
            if reason == wgpu::DeviceLostReason::Destroyed {
                return;
            }
            let mut g = e2.lock().unwrap_or_else(|p| p.into_inner());
            if g.is_none() {
                *g = Some(format!("device lost ({reason:?}): {msg}"));
            }
        });
        tracing::debug!(adapter = %info.name, backend = ?info.backend, "opened GPU device");
        Ok(GpuContext { device, queue, info, limits, adapter: adapter.clone(), errors, oversize: Default::default() })
    }

    /// Largest storage buffer binding, in bytes.
    /// Notes that a buffer `label` of `bytes` was asked for past one binding (the caller
    /// makes a placeholder instead); the first such stays until taken.
    pub fn note_oversize(&self, label: &str, bytes: u64) {
        let mut g = self.oversize.lock().unwrap_or_else(|p| p.into_inner());
        if g.is_none() {
            *g = Some((label.to_string(), bytes));
        }
    }

    /// The first buffer asked for past one binding since the last call (label, bytes).
    pub fn take_oversize(&self) -> Option<(String, u64)> {
        self.oversize.lock().unwrap_or_else(|p| p.into_inner()).take()
    }

    /// An error naming `what` (a flag or file) when a buffer past one binding was asked for
    /// since the last check: "`context` needs a N MiB GPU buffer (label), past ...; `advice`".
    pub fn check_oversize(&self, what: &str, context: &str, advice: &str) -> Result<()> {
        let Some((label, bytes)) = self.take_oversize() else { return Ok(()) };
        let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
        Err(Error::invalid(
            what,
            format!(
                "{context} needs a {:.1} MiB GPU buffer ({label}), past the {:.1} MiB one binding of {} may hold; {advice}",
                mib(bytes),
                mib(self.max_binding()),
                self.info.name
            ),
        ))
    }

    pub fn max_binding(&self) -> u64 {
        self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size)
    }

    /// Runs `f` inside validation and out-of-memory error scopes and turns what they
    /// catch (or an earlier uncaptured error / device loss) into [`Error::Gpu`].
    pub fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let v = pollster::block_on(val.pop());
        let o = pollster::block_on(oom.pop());
        if let Some(e) = o {
            return Err(Error::Gpu(format!("{what}: out of GPU memory: {e}")));
        }
        if let Some(e) = v {
            return Err(Error::Gpu(format!("{what}: {e}")));
        }
        self.check()?;
        Ok(out)
    }

    /// Reports an error captured outside a scope, or device loss.
    pub fn check(&self) -> Result<()> {
        self.check_oversize("input", "the input", "give smaller inputs")?;
        let g = self.errors.lock().unwrap_or_else(|p| p.into_inner());
        match &*g {
            Some(e) => Err(Error::Gpu(e.clone())),
            None => Ok(()),
        }
    }

    /// Waits for all submitted work.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Gpu(format!("waiting for the device: {e}")))?;
        self.check()
    }

    /// A compute pipeline for composed kernel `name` with an explicit layout.
    pub fn pipeline(&self, name: &str, layout: &wgpu::BindGroupLayout) -> Result<wgpu::ComputePipeline> {
        self.scoped(&format!("building kernel {name}"), || compile(&self.device, name, layout))
    }

    /// Name, backend and type, and on llvmpipe its worker threads where LP_NUM_THREADS sets them.
    pub fn adapter_label(&self) -> String {
        let threads = match std::env::var(LLVMPIPE_THREADS_ENV) {
            Ok(n) if self.info.name.contains("llvmpipe") => format!(", {LLVMPIPE_THREADS_ENV}={n}"),
            _ => String::new(),
        };
        format!("{} ({:?}, {:?}{threads})", self.info.name, self.info.backend, self.info.device_type)
    }
}

/// Compiles composed kernel `name` with an explicit layout. Outside an error scope a driver's
/// error reaches the device's uncaptured-error handler, which [`GpuContext::check`] reports.
pub fn compile(device: &wgpu::Device, name: &str, layout: &wgpu::BindGroupLayout) -> wgpu::ComputePipeline {
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(name),
        source: wgpu::ShaderSource::Wgsl(super::shaders::source(name).into()),
    });
    let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(name),
        bind_group_layouts: &[Some(layout)],
        immediate_size: 0,
    });
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(name),
        layout: Some(&pl),
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    })
}
