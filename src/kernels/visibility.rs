//! Host side of the visibility kernels: vis_poses, vis_bin, vis_forward (or its subgroup and
//! tile variants), vis_sum, vis_reduce and vis_grad (or vis_grad_sg, or vis_grad_tiles with
//! vis_grad_gather) in shaders/, which share one bind group layout
//! (shaders/common/vis_bindings.wgsl). The tile variants run on adapters whose subgroups have
//! exactly 8 lanes (llvmpipe); the others everywhere.
//!
//! The map is processed in row bands small enough that every buffer fits the adapter's
//! `max_storage_buffer_binding_size`; results of all bands are accumulated on the GPU.
//! CPU twin: [`crate::reference::visibility`].

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::shaders::consts;
use crate::gpu::{read_buffer, storage_buffer, uniform_buffer, GpuContext};
use crate::map::BeliefMap;
use crate::reference::visibility::VisSums;
use crate::sensor::{Sensor, EPS_J};
use crate::trajectory::{Pose, TrajectorySet};

/// Tile width and height of vis_bin / vis_forward / the tile kernels (whose 8 lanes are the 8
/// columns and whose 16 written-out rows are the rows), from vis_bindings.wgsl.
const TILE_W: usize = consts::vis_bindings::TILE_W as usize;
const TILE_H: usize = consts::vis_bindings::TILE_H as usize;
/// Poses per workgroup of vis_grad (vis_grad_walk.wgsl).
const GRAD_POSES: u32 = consts::vis_grad_walk::GRAD_POSES;
/// Cells per workgroup of vis_sum (vis_sum.wgsl).
const SUM_CHUNK: usize = consts::vis_sum::SUM_CHUNK as usize;

/// Keep in sync with `VisParams` in shaders/common/vis_bindings.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct VisParams {
    pub width: u32,
    pub band_rows: u32,
    pub row0: u32,
    pub n_traj: u32,
    pub n_poses: u32,
    pub tiles_x: u32,
    pub tiles_y: u32,
    pub accumulate: u32,
    pub r_max: f32,
    pub half_fov: f32,
    pub k_r: f32,
    pub k_theta: f32,
    pub r_cut: f32,
    pub eps_j: f32,
    pub n_values: u32,
    pub win: u32,
    pub n_chunks: u32,
    pub traj_group: u32,
    pub grouped: u32,
    /// 1: vis_forward_tiles writes per-tile partial sums and vis_sum does not run.
    pub fwd_sums: u32,
}

/// What [`VisibilityPlan::execute`] should compute and read back.
#[derive(Debug, Clone, Copy, Default)]
pub struct VisRequest {
    pub gradient: bool,
    /// Read back V_union (H x W).
    pub union_map: bool,
    /// Read back every V_b (K x H x W).
    pub traj_maps: bool,
}

#[derive(Debug, Clone, Default)]
pub struct VisOutput {
    pub sums: Option<VisSums>,
    /// dJ/d(x, y, theta) per pose, in trajectory order.
    pub grad: Vec<[f32; 3]>,
    pub union_map: Vec<f32>,
    pub traj_maps: Vec<f32>,
}

/// The six pipelines and their layout, built once per device.
pub struct VisibilityKernels {
    layout: wgpu::BindGroupLayout,
    poses: wgpu::ComputePipeline,
    bin: wgpu::ComputePipeline,
    forward: wgpu::ComputePipeline,
    /// Which variants `forward` and `grad` are (for --profile).
    forward_name: &'static str,
    grad_name: &'static str,
    sum: wgpu::ComputePipeline,
    reduce: wgpu::ComputePipeline,
    grad: wgpu::ComputePipeline,
    union: wgpu::ComputePipeline,
    /// vis_grad_tiles and vis_grad_gather (subgroups of exactly 8 lanes), which plans use
    /// instead of `grad` where their partial sums fit a binding.
    tiles: Option<(wgpu::ComputePipeline, wgpu::ComputePipeline)>,
}

fn layout_entry(binding: u32, ty: wgpu::BufferBindingType) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer { ty, has_dynamic_offset: false, min_binding_size: None },
        count: None,
    }
}

impl crate::gpu::KernelSet for VisibilityKernels {
    type Options = ();

    fn build(ctx: &GpuContext, _: &()) -> Result<Self> {
        Self::new(ctx)
    }
}

impl VisibilityKernels {
    /// Builds the pipelines, with the subgroup variants of vis_forward and vis_grad where the
    /// device has subgroups, and the tile-major forward and gradient (vis_forward_tiles,
    /// vis_grad_tiles) where they have exactly 8 lanes.
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        Self::with_subgroups(ctx, ctx.device.features().contains(wgpu::Features::SUBGROUP))
    }

    /// As [`Self::new`] with subgroups on or off (tests run both).
    pub fn with_subgroups(ctx: &GpuContext, subgroups: bool) -> Result<Self> {
        Self::with_variants(ctx, subgroups, subgroups && Self::eight_lanes(ctx))
    }

    /// Whether the adapter's subgroups have exactly 8 lanes, which the tile kernels need (their
    /// workgroup of 8 must be one subgroup).
    pub fn eight_lanes(ctx: &GpuContext) -> bool {
        ctx.device.features().contains(wgpu::Features::SUBGROUP)
            && ctx.info.subgroup_min_size == 8
            && ctx.info.subgroup_max_size == 8
    }

    /// As [`Self::new`] with each variant chosen explicitly: `subgroups` for vis_forward_sg and
    /// vis_grad_sg, `tiles` for vis_forward_tiles and vis_grad_tiles + vis_grad_gather (plans
    /// keep vis_grad_sg for a gradient whose partial sums do not fit a binding).
    pub fn with_variants(ctx: &GpuContext, subgroups: bool, tiles: bool) -> Result<Self> {
        use wgpu::BufferBindingType as T;
        if subgroups && !ctx.device.features().contains(wgpu::Features::SUBGROUP) {
            return Err(Error::Gpu(format!("{} has no subgroup support", ctx.info.name)));
        }
        if tiles && !Self::eight_lanes(ctx) {
            return Err(Error::Gpu(format!("{} has no subgroups of exactly 8 lanes", ctx.info.name)));
        }
        let ro = T::Storage { read_only: true };
        let rw = T::Storage { read_only: false };
        let layout = ctx.device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("visibility"),
            entries: &[
                layout_entry(0, T::Uniform),
                layout_entry(1, rw),
                layout_entry(2, ro),
                layout_entry(3, ro),
                layout_entry(4, rw),
                layout_entry(5, rw),
                layout_entry(6, rw),
                layout_entry(7, rw),
                layout_entry(8, rw),
                layout_entry(9, rw),
            ],
        });
        let forward_name = match (tiles, subgroups) {
            (true, _) => "vis_forward_tiles",
            (false, true) => "vis_forward_sg",
            (false, false) => "vis_forward",
        };
        let grad_name = if subgroups { "vis_grad_sg" } else { "vis_grad" };
        Ok(VisibilityKernels {
            poses: ctx.pipeline("vis_poses", &layout)?,
            bin: ctx.pipeline("vis_bin", &layout)?,
            forward: ctx.pipeline(forward_name, &layout)?,
            forward_name,
            sum: ctx.pipeline("vis_sum", &layout)?,
            reduce: ctx.pipeline("vis_reduce", &layout)?,
            grad: ctx.pipeline(grad_name, &layout)?,
            grad_name,
            union: ctx.pipeline("vis_union", &layout)?,
            tiles: if tiles {
                Some((ctx.pipeline("vis_grad_tiles", &layout)?, ctx.pipeline("vis_grad_gather", &layout)?))
            } else {
                None
            },
            layout,
        })
    }
}

#[derive(Debug, Clone, Copy)]
struct Band {
    row0: usize,
    rows: usize,
}

/// Buffers for one (map, trajectory shape, sensor) problem, reusable across pose updates.
pub struct VisibilityPlan {
    height: usize,
    width: usize,
    n_traj: usize,
    n_poses: usize,
    sensor: Sensor,
    weights: Vec<f32>,
    bands: Vec<Band>,
    params: wgpu::Buffer,
    poses: wgpu::Buffer,
    belief: wgpu::Buffer,
    vb: wgpu::Buffer,
    logq: wgpu::Buffer,
    sums: wgpu::Buffer,
    grad: wgpu::Buffer,
    bind: wgpu::BindGroup,
    /// vis_forward's trajectory groups (1 = all at once) and trajectories per group.
    groups: usize,
    traj_group: usize,
    /// The gradient runs vis_grad_tiles + vis_grad_gather (else the walk, vis_grad[_sg]).
    tile_grad: bool,
    /// vis_forward_tiles writes the partial sums (tile kernels, no trajectory groups).
    fwd_sums: bool,
}

/// Rows of partial sums in the sums buffer of a band of `cells` cells in `tiles` tiles: vis_sum's
/// chunks, or one per tile where vis_forward_tiles writes them; the larger of the two.
fn partial_rows(cells: u64, tiles: u64) -> u64 {
    cells.div_ceil(SUM_CHUNK as u64).max(tiles)
}

/// Workgroups for `n` in a 1-D dispatch, split into y where x would pass 65535.
fn grid_1d(n: u32) -> [u32; 3] {
    let gx = n.min(65535);
    [gx, n.div_ceil(gx.max(1)), 1]
}

fn n_values(k: usize) -> usize {
    2 * k + 3
}

/// Largest band height whose buffers each fit `limit` bytes (a multiple of TILE_H unless the
/// whole map fits), or an error when not even one row fits.
/// `tile_grad`: the plan also holds vis_grad_tiles' partial sums (16 bytes per tile and pose).
fn band_rows(h: usize, w: usize, k: usize, p: usize, tile_grad: bool, limit: u64, max_groups: u64) -> Result<usize> {
    let tiles_x = w.div_ceil(TILE_W) as u64;
    let nv = n_values(k) as u64;
    let fits = |rows: usize| -> bool {
        let r = rows as u64;
        let tiles = tiles_x * r.div_ceil(TILE_H as u64);
        let cells = r * w as u64;
        let chunks = partial_rows(cells, tiles);
        // vb (K maps), logq (two floats a cell), bins, sums, partial
        let partial = if tile_grad { tiles * p as u64 * 16 } else { 0 };
        let biggest = [cells * 4 * k.max(2) as u64, tiles * (k + p) as u64 * 4, (1 + chunks) * nv * 4, partial];
        biggest.iter().all(|&b| b <= limit)
            && tiles.div_ceil(consts::vis_bin::WG as u64) <= max_groups
            && r.div_ceil(TILE_H as u64) <= max_groups
    };
    if fits(h) {
        return Ok(h);
    }
    // Largest multiple of the tile height that fits; binary search over tile rows.
    let (mut lo, mut hi) = (0usize, h.div_ceil(TILE_H));
    while lo < hi {
        let mid = (lo + hi).div_ceil(2);
        if fits(mid * TILE_H) {
            lo = mid;
        } else {
            hi = mid - 1;
        }
    }
    if lo > 0 {
        return Ok(lo * TILE_H);
    }
    let one = (1..TILE_H.min(h)).rev().find(|&r| fits(r));
    one.ok_or_else(|| {
        Error::invalid(
            "visibility",
            format!(
                "a single row of {w} cells with K = {k} trajectories and {p} poses does not fit one \
                 GPU binding of {limit} bytes"
            ),
        )
    })
}

/// Pose budget of one vis_forward group on CPU adapters: a cell's loops over the poses
/// near it (with the subgroup walk's chunk loop and a few iterations per trajectory) must
/// stay under llvmpipe's 65535 loop iterations per invocation.
pub const GROUP_POSES: usize = 40_000;

impl VisibilityPlan {
    /// Allocates buffers for `belief` and trajectories of the given lengths. `binding_limit`
    /// overrides the adapter's binding size (tests use it to force banding).
    pub fn new(
        ctx: &GpuContext,
        kernels: &VisibilityKernels,
        belief: &BeliefMap,
        lengths: &[usize],
        sensor: Sensor,
        binding_limit: Option<u64>,
    ) -> Result<Self> {
        sensor.validate()?;
        let (h, w, k) = (belief.height, belief.width, lengths.len());
        if k == 0 {
            return Err(Error::invalid("trajectories", "no trajectories"));
        }
        if let Some(i) = lengths.iter().position(|&n| n == 0) {
            return Err(Error::invalid("trajectories", format!("trajectory {i} has no poses")));
        }
        let p: usize = lengths.iter().sum();
        let max_groups = ctx.limits.max_compute_workgroups_per_dimension as u64;
        if p.div_ceil(consts::vis_poses::WG as usize) as u64 > max_groups
            || k as u64 > max_groups
            || n_values(k) as u64 > max_groups
        {
            return Err(Error::invalid("trajectories", format!("{k} trajectories / {p} poses exceed one dispatch")));
        }
        // llvmpipe quietly ends an invocation's loops after 65535 iterations in all, and a
        // cell walks every pose near it: on CPU adapters vis_forward takes the trajectories
        // in groups of at most GROUP_POSES poses (one trajectory may not exceed that).
        let max_len = lengths.iter().copied().max().unwrap_or(1);
        let (traj_group, groups) = if ctx.info.device_type == wgpu::DeviceType::Cpu {
            if max_len + 3 > GROUP_POSES {
                return Err(Error::invalid(
                    "trajectories",
                    format!(
                        "a trajectory of {max_len} poses exceeds the {} a software adapter ({}) can evaluate per \
                         cell (its loops stop after 65535 iterations); use --cpu or a GPU",
                        GROUP_POSES - 3,
                        ctx.info.name
                    ),
                ));
            }
            let g = (GROUP_POSES / (max_len + 3)).max(1);
            (g, k.div_ceil(g))
        } else {
            (k, 1)
        };
        if groups as u64 > max_groups {
            return Err(Error::invalid("trajectories", format!("{k} trajectories need too many groups")));
        }
        let limit = binding_limit.unwrap_or(ctx.max_binding()).min(ctx.max_binding());
        if (p as u64) * 32 > limit {
            return Err(Error::invalid("trajectories", format!("{p} poses do not fit one GPU binding")));
        }
        // the tile-major gradient where the kernels have it and its partial sums fit a binding
        // with at least one tile row, else the walk
        let tiled = kernels
            .tiles
            .as_ref()
            .and_then(|_| band_rows(h, w, k, p, true, limit, max_groups).ok())
            .filter(|&r| r >= TILE_H.min(h));
        let tile_grad = tiled.is_some();
        let rows = match tiled {
            Some(r) => r,
            None => band_rows(h, w, k, p, false, limit, max_groups)?,
        };
        let bands: Vec<Band> = (0..h).step_by(rows).map(|row0| Band { row0, rows: rows.min(h - row0) }).collect();
        let tiles = w.div_ceil(TILE_W) * rows.div_ceil(TILE_H);
        let cells = (rows * w) as u64;
        let nv = n_values(k) as u64;
        tracing::debug!(bands = bands.len(), rows, "visibility plan");

        let offsets: Vec<u32> = std::iter::once(0)
            .chain(lengths.iter().scan(0u32, |acc, &n| {
                *acc += n as u32;
                Some(*acc)
            }))
            .collect();
        let plan = ctx.scoped("allocating visibility buffers", || {
            let params = uniform_buffer(ctx, "vis params", std::mem::size_of::<VisParams>() as u64);
            let poses = storage_buffer(ctx, "vis poses", p as u64 * 32);
            let off = storage_buffer(ctx, "vis traj_off", (k as u64 + 1) * 4);
            ctx.queue.write_buffer(&off, 0, bytemuck::cast_slice(&offsets));
            let belief_buf = storage_buffer(ctx, "vis belief", cells * 4);
            let bins = storage_buffer(ctx, "vis bins", tiles as u64 * (k + p) as u64 * 4);
            let vb = storage_buffer(ctx, "vis vb", cells * 4 * k as u64);
            let logq = storage_buffer(ctx, "vis logq", cells * 8);
            let chunks = partial_rows(cells, tiles as u64);
            let sums = storage_buffer(ctx, "vis sums", (1 + chunks) * nv * 4);
            let grad = storage_buffer(ctx, "vis grad", p as u64 * 16);
            let partial = storage_buffer(ctx, "vis partial", if tile_grad { tiles as u64 * p as u64 * 16 } else { 16 });
            let bufs = [&params, &poses, &off, &belief_buf, &bins, &vb, &logq, &sums, &grad, &partial];
            let entries: Vec<_> = bufs
                .iter()
                .enumerate()
                .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
                .collect();
            let bind = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("visibility"),
                layout: &kernels.layout,
                entries: &entries,
            });
            VisibilityPlan {
                height: h,
                width: w,
                n_traj: k,
                n_poses: p,
                groups,
                traj_group,
                tile_grad,
                fwd_sums: kernels.tiles.is_some() && groups == 1,
                sensor,
                weights: belief.weights(),
                bands,
                params,
                poses,
                belief: belief_buf,
                vb,
                logq,
                sums,
                grad,
                bind,
            }
        })?;
        // A single band's belief and parameters never change: upload them once, not on
        // every execute (the planner's guidance loop executes a plan many times).
        if plan.bands.len() == 1 {
            plan.write_band(ctx, plan.bands[0], false);
        }
        Ok(plan)
    }

    pub fn n_bands(&self) -> usize {
        self.bands.len()
    }

    /// Whether the gradient runs the tile-major kernels (vis_grad_tiles + vis_grad_gather).
    pub fn tile_grad(&self) -> bool {
        self.tile_grad
    }

    /// Replaces the belief map by another of the same size (reusing every buffer).
    pub fn set_belief(&mut self, ctx: &GpuContext, belief: &BeliefMap) -> Result<()> {
        if (belief.height, belief.width) != (self.height, self.width) {
            return Err(Error::invalid(
                "belief",
                format!(
                    "{} x {} map for a plan built for {} x {}",
                    belief.height, belief.width, self.height, self.width
                ),
            ));
        }
        self.weights = belief.weights();
        if self.bands.len() == 1 {
            self.write_band(ctx, self.bands[0], false);
        }
        Ok(())
    }

    /// The pose buffer: prepared poses in the first P vec4, raw (x, y, theta, 0) poses in the
    /// second P (what `set_poses` writes and GPU producers may write instead).
    pub fn pose_buffer(&self) -> &wgpu::Buffer {
        &self.poses
    }

    /// dJ/d(x, y, theta, 0) of every pose after a gradient run.
    pub fn grad_buffer(&self) -> &wgpu::Buffer {
        &self.grad
    }

    /// Records the whole forward + gradient of a single-band plan into `enc` (no readback),
    /// for callers that keep poses and gradient on the GPU; `None` when the map needs bands
    /// (then use [`VisibilityPlan::execute`]).
    pub fn record_gradient(&self, kernels: &VisibilityKernels, enc: &mut wgpu::CommandEncoder) -> Option<()> {
        if self.bands.len() != 1 {
            return None;
        }
        self.record(kernels, enc, self.bands[0], true, true);
        Some(())
    }

    /// Uploads poses (all trajectories concatenated, in the order of `lengths`).
    pub fn set_poses(&self, ctx: &GpuContext, poses: &[Pose]) -> Result<()> {
        if poses.len() != self.n_poses {
            return Err(Error::invalid("poses", format!("{} poses given, plan has {}", poses.len(), self.n_poses)));
        }
        let mut data = Vec::with_capacity(poses.len() * 4);
        for p in poses {
            // the heading reduced to (-pi, pi] in f64 through its sine and cosine, as the twin
            // sees it: 1e9 or 1e30 radians would lose every digit in f32
            let th = p.theta.sin().atan2(p.theta.cos());
            data.extend_from_slice(&[p.x as f32, p.y as f32, th as f32, 0.0]);
        }
        // raw poses live in the second half; vis_poses prepares the first
        ctx.queue.write_buffer(&self.poses, self.n_poses as u64 * 16, bytemuck::cast_slice(&data));
        Ok(())
    }

    /// Tiles across and down one band.
    fn tile_grid(&self, band: Band) -> (u32, u32) {
        (self.width.div_ceil(TILE_W) as u32, band.rows.div_ceil(TILE_H) as u32)
    }

    /// vis_sum's chunks of one band.
    fn sum_chunks(&self, band: Band) -> u32 {
        (band.rows * self.width).div_ceil(SUM_CHUNK) as u32
    }

    fn params(&self, band: Band, accumulate: bool) -> VisParams {
        let s = &self.sensor;
        let (tiles_x, tiles_y) = self.tile_grid(band);
        VisParams {
            width: self.width as u32,
            band_rows: band.rows as u32,
            row0: band.row0 as u32,
            n_traj: self.n_traj as u32,
            n_poses: self.n_poses as u32,
            tiles_x,
            tiles_y,
            accumulate: accumulate as u32,
            r_max: s.r_max as f32,
            half_fov: s.half_fov() as f32,
            k_r: s.k_r as f32,
            k_theta: s.k_theta as f32,
            r_cut: s.r_cut() as f32,
            eps_j: EPS_J as f32,
            n_values: n_values(self.n_traj) as u32,
            win: s.r_cut().ceil() as u32,
            n_chunks: if self.fwd_sums { tiles_x * tiles_y } else { self.sum_chunks(band) },
            traj_group: self.traj_group as u32,
            grouped: (self.groups > 1) as u32,
            fwd_sums: self.fwd_sums as u32,
        }
    }

    /// The dispatches of one band, in order: (kernel name, pipeline, workgroups).
    fn dispatches<'k>(
        &self,
        kernels: &'k VisibilityKernels,
        band: Band,
        reduce: bool,
        grad: bool,
    ) -> Vec<(&'static str, &'k wgpu::ComputePipeline, [u32; 3])> {
        let (tiles_x, tiles_y) = self.tile_grid(band);
        let (k, p) = (self.n_traj as u32, self.n_poses as u32);
        let mut d = vec![
            ("vis_poses", &kernels.poses, [p.div_ceil(consts::vis_poses::WG), 1, 1]),
            ("vis_bin", &kernels.bin, [(tiles_x * tiles_y).div_ceil(consts::vis_bin::WG), k, 1]),
            (kernels.forward_name, &kernels.forward, [tiles_x, tiles_y, self.groups as u32]),
        ];
        if self.groups > 1 {
            d.push((
                "vis_union",
                &kernels.union,
                grid_1d((band.rows * self.width).div_ceil(consts::vis_union::WG as usize) as u32),
            ));
        }
        if reduce {
            if !self.fwd_sums {
                d.push(("vis_sum", &kernels.sum, [self.sum_chunks(band), k + 1, 1]));
            }
            d.push(("vis_reduce", &kernels.reduce, [n_values(self.n_traj) as u32, 1, 1]));
        }
        if grad {
            if let (true, Some((tiles, gather))) = (self.tile_grad, &kernels.tiles) {
                d.push(("vis_grad_tiles", tiles, [tiles_x, tiles_y, self.groups as u32]));
                d.push(("vis_grad_gather", gather, grid_1d(p.div_ceil(consts::vis_grad_gather::WG))));
            } else {
                d.push((kernels.grad_name, &kernels.grad, grid_1d(p.div_ceil(GRAD_POSES))));
            }
        }
        d
    }

    /// Records the dispatches of one band into one compute pass of `enc`.
    fn record(
        &self,
        kernels: &VisibilityKernels,
        enc: &mut wgpu::CommandEncoder,
        band: Band,
        reduce: bool,
        grad: bool,
    ) {
        let mut pass =
            enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("visibility"), timestamp_writes: None });
        pass.set_bind_group(0, &self.bind, &[]);
        for (_, pipeline, [x, y, z]) in self.dispatches(kernels, band, reduce, grad) {
            pass.set_pipeline(pipeline);
            pass.dispatch_workgroups(x, y, z);
        }
    }

    /// Debug mode: runs the first band's dispatches one submit at a time, waiting after each,
    /// and returns the wall time of each kernel in ms (for `bench visibility --profile`).
    pub fn profile(&self, ctx: &GpuContext, kernels: &VisibilityKernels, gradient: bool) -> Result<Vec<(String, f64)>> {
        let band = self.bands[0];
        self.upload_band(ctx, band, false);
        ctx.wait()?;
        let mut out = Vec::new();
        for (name, pipeline, [x, y, z]) in self.dispatches(kernels, band, true, gradient) {
            let t0 = std::time::Instant::now();
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                pass.set_bind_group(0, &self.bind, &[]);
                pass.set_pipeline(pipeline);
                pass.dispatch_workgroups(x, y, z);
            }
            ctx.queue.submit([enc.finish()]);
            ctx.wait()?;
            out.push((name.to_string(), t0.elapsed().as_secs_f64() * 1e3));
        }
        Ok(out)
    }

    /// Makes `band` current on the GPU; a no-op for single-band plans (uploaded at creation).
    fn upload_band(&self, ctx: &GpuContext, band: Band, accumulate: bool) {
        if self.bands.len() > 1 {
            self.write_band(ctx, band, accumulate);
        }
    }

    fn write_band(&self, ctx: &GpuContext, band: Band, accumulate: bool) {
        ctx.queue.write_buffer(&self.params, 0, bytemuck::bytes_of(&self.params(band, accumulate)));
        let a = band.row0 * self.width;
        let b = a + band.rows * self.width;
        ctx.queue.write_buffer(&self.belief, 0, bytemuck::cast_slice(&self.weights[a..b]));
    }

    /// Runs the kernels on the uploaded poses and reads back what `req` asks for.
    pub fn execute(&self, ctx: &GpuContext, kernels: &VisibilityKernels, req: VisRequest) -> Result<VisOutput> {
        let mut out = VisOutput::default();
        let cells = self.height * self.width;
        if req.union_map {
            out.union_map = vec![0.0; cells];
        }
        if req.traj_maps {
            out.traj_maps = vec![0.0; cells * self.n_traj];
        }
        let single = self.bands.len() == 1;
        ctx.scoped("visibility", || -> Result<()> {
            for (i, &band) in self.bands.iter().enumerate() {
                self.upload_band(ctx, band, i > 0);
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                self.record(kernels, &mut enc, band, true, req.gradient && single);
                ctx.queue.submit([enc.finish()]);
                self.read_maps(ctx, band, &mut out, req)?;
            }
            if req.gradient && !single {
                // J's normaliser is known only now: recompute each band's logq, then accumulate.
                for (i, &band) in self.bands.iter().enumerate() {
                    self.upload_band(ctx, band, i > 0);
                    let mut enc = ctx.device.create_command_encoder(&Default::default());
                    self.record(kernels, &mut enc, band, false, true);
                    ctx.queue.submit([enc.finish()]);
                }
            }
            Ok(())
        })??;
        let nv = n_values(self.n_traj);
        let raw: Vec<f32> = bytemuck::cast_slice(&read_buffer(ctx, &self.sums, 0, nv as u64 * 4)?).to_vec();
        let k2 = 2 * self.n_traj;
        out.sums = Some(VisSums {
            per_traj: (0..self.n_traj).map(|b| (raw[2 * b] as f64, raw[2 * b + 1] as f64)).collect(),
            union_bv: raw[k2] as f64,
            union_v: raw[k2 + 1] as f64,
            belief: raw[k2 + 2] as f64,
        });
        if req.gradient {
            let g: Vec<[f32; 4]> =
                bytemuck::cast_slice(&read_buffer(ctx, &self.grad, 0, self.n_poses as u64 * 16)?).to_vec();
            out.grad = g.into_iter().map(|v| [v[0], v[1], v[2]]).collect();
        }
        Ok(out)
    }

    fn read_maps(&self, ctx: &GpuContext, band: Band, out: &mut VisOutput, req: VisRequest) -> Result<()> {
        let n = band.rows * self.width;
        let at = band.row0 * self.width;
        if req.union_map {
            let lq: Vec<[f32; 2]> = bytemuck::cast_slice(&read_buffer(ctx, &self.logq, 0, n as u64 * 8)?).to_vec();
            for (o, l) in out.union_map[at..at + n].iter_mut().zip(lq) {
                *o = -(l[0] as f64).exp_m1() as f32;
            }
        }
        if req.traj_maps {
            let cells = self.height * self.width;
            for b in 0..self.n_traj {
                let v = read_buffer(ctx, &self.vb, (b * n) as u64 * 4, n as u64 * 4)?;
                out.traj_maps[b * cells + at..b * cells + at + n].copy_from_slice(bytemuck::cast_slice(&v));
            }
        }
        Ok(())
    }
}

/// One-shot convenience: plan, upload and execute for a trajectory set.
pub fn run_visibility(
    ctx: &GpuContext,
    kernels: &VisibilityKernels,
    belief: &BeliefMap,
    trajs: &TrajectorySet,
    sensor: Sensor,
    req: VisRequest,
) -> Result<VisOutput> {
    let lengths: Vec<usize> = trajs.trajectories.iter().map(|t| t.poses.len()).collect();
    // f32 sums of a belief with values near f32's largest overflow: the GPU sees the belief
    // divided by its largest value and the belief-weighted sums are scaled back in f64 (every
    // metric but J's epsilon is a ratio of them, unchanged by the scale)
    let top = belief.data.iter().copied().filter(|v| v.is_finite()).fold(0.0f32, f32::max) as f64;
    let scale = if top > BELIEF_SCALE_ABOVE { top } else { 1.0 };
    let scaled;
    let belief = if scale != 1.0 {
        let data = belief.data.iter().map(|&v| (v as f64 / scale) as f32).collect();
        scaled = BeliefMap { height: belief.height, width: belief.width, data };
        &scaled
    } else {
        belief
    };
    let plan = VisibilityPlan::new(ctx, kernels, belief, &lengths, sensor, None)?;
    let poses: Vec<Pose> = trajs.trajectories.iter().flat_map(|t| t.poses.iter().copied()).collect();
    plan.set_poses(ctx, &poses)?;
    let mut out = plan.execute(ctx, kernels, req)?;
    if let Some(s) = &mut out.sums {
        for t in &mut s.per_traj {
            t.0 *= scale;
        }
        s.union_bv *= scale;
        s.belief *= scale;
    }
    Ok(out)
}

/// Beliefs whose largest value is above this are scaled to at most 1 for the GPU's f32 sums.
pub const BELIEF_SCALE_ABOVE: f64 = 1e6;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_size_matches_wgsl() {
        // 20 four-byte fields in vis_bindings.wgsl's VisParams.
        assert_eq!(std::mem::size_of::<VisParams>(), 80);
        let src = crate::gpu::shaders::source("vis_forward");
        let start = src.find("struct VisParams {").unwrap();
        let body = &src[start..start + src[start..].find('}').unwrap()];
        let fields = body.lines().filter(|l| l.contains(':') && !l.trim_start().starts_with("//")).count();
        assert_eq!(fields * 4, std::mem::size_of::<VisParams>());
    }

    #[test]
    fn bands_fit_the_limit() {
        // 256 x 256, K = 5, P = 720 under a 256 KiB limit: vb allows 51 rows, the bins of
        // 32 tiles x 725 entries per tile row allow two tile rows, so 32 rows.
        let rows = band_rows(256, 256, 5, 720, false, 256 * 1024, 65535).unwrap();
        assert_eq!(rows, 2 * TILE_H);
        assert!(rows * 256 * 4 * 5 <= 256 * 1024);
        assert_eq!(band_rows(256, 256, 5, 720, false, 1 << 30, 65535).unwrap(), 256);
        assert!(band_rows(256, 100_000, 64, 10, false, 1024, 65535).is_err());
        // Under 1 MiB the walk's bins allow 11 tile rows; the tile kernel's partial sums,
        // 32 tiles x 720 poses x 16 bytes per tile row, only two.
        assert_eq!(band_rows(256, 256, 5, 720, false, 1 << 20, 65535).unwrap(), 11 * TILE_H);
        assert_eq!(band_rows(256, 256, 5, 720, true, 1 << 20, 65535).unwrap(), 2 * TILE_H);
    }
}
