//! Scoring and rendering a plan: the paper's visibility model on the GPU (or its f64 CPU
//! twin), the metrics, and the three-panel render.

use std::path::Path;

use crate::error::{Error, Result};
use crate::gpu::Engine;
use crate::io::image::save_png;
use crate::kernels::visibility::{run_visibility, VisRequest, VisibilityKernels};
use crate::map::BeliefMap;
use crate::reference::visibility::VisSums;
use crate::render::{render_panels, RenderInput};
use crate::sensor::Sensor;
use crate::trajectory::TrajectorySet;

/// One forward pass of the visibility model.
pub struct Scored {
    pub sums: VisSums,
    /// V_union (H x W) when asked for, else empty.
    pub union_map: Vec<f32>,
    /// What computed it: the adapter, or the CPU twin.
    pub scorer: String,
}

pub const CPU_TWIN: &str = "CPU twin (f64)";

/// The forward pass on `engine`'s GPU, or on the f64 CPU twin when `engine` is None.
pub fn score(
    engine: Option<&Engine>,
    belief: &BeliefMap,
    trajs: &TrajectorySet,
    sensor: Sensor,
    union_map: bool,
) -> Result<Scored> {
    if trajs.is_empty() {
        return Err(Error::invalid("trajectories", "no trajectories"));
    }
    let Some(engine) = engine else {
        let t: Vec<_> = trajs.trajectories.iter().map(|t| t.poses.clone()).collect();
        let f = crate::reference::visibility::forward(belief, &t, &sensor);
        let map = if union_map { f.union_map().into_iter().map(|v| v as f32).collect() } else { Vec::new() };
        return Ok(Scored { sums: f.sums, union_map: map, scorer: CPU_TWIN.into() });
    };
    let kernels = engine.kernels::<VisibilityKernels>()?;
    let req = VisRequest { union_map, ..Default::default() };
    let out = run_visibility(&engine.ctx, &kernels, belief, trajs, sensor, req)?;
    let sums = out.sums.ok_or_else(|| Error::Gpu("no sums read back".into()))?;
    Ok(Scored { sums, union_map: out.union_map, scorer: engine.adapter_label() })
}

/// How a render looks beyond its data.
#[derive(Debug, Clone, Copy)]
pub struct Look {
    /// Metres per grid cell (a scale bar and north arrow).
    pub metres_per_px: Option<f64>,
    /// Size factor of the figure.
    pub scale: f64,
    pub format: crate::eval::plot::Format,
}

impl Default for Look {
    fn default() -> Self {
        Look { metres_per_px: None, scale: 1.0, format: crate::eval::plot::Format::Png }
    }
}

/// Renders belief | visibility | belief left with the planned `trajs` (and the `flown` paths,
/// grid px, over them) to the PNG `out`; the belief is blended over `image` by `rho` when given.
pub fn render(
    engine: Option<&Engine>,
    belief: &BeliefMap,
    image: Option<&Path>,
    rho: f64,
    trajs: &TrajectorySet,
    flown: Option<&[Vec<(f64, f64)>]>,
    sensor: Sensor,
    look: Look,
    out: &Path,
) -> Result<VisSums> {
    if !(0.0..=1.0).contains(&rho) {
        return Err(Error::invalid("rho", format!("{rho} is not in [0, 1]")));
    }
    let rgb = image.map(crate::io::image::read_rgb).transpose()?;
    let scored = score(engine, belief, trajs, sensor, true)?;
    let input = RenderInput {
        height: belief.height,
        width: belief.width,
        belief: &belief.data,
        visibility: &scored.union_map,
        trajectories: trajs,
        overlay: rgb.as_ref().map(|i| (i, rho)),
        flown,
        metres_per_px: look.metres_per_px,
        scale: look.scale,
    };
    match look.format {
        crate::eval::plot::Format::Png => save_png(&image::DynamicImage::ImageRgb8(render_panels(&input)?), out)?,
        crate::eval::plot::Format::Svg => {
            let svg = crate::render::render_panels_svg(&input)?;
            crate::io::atomic_write(out, |w| w.write_all(svg.as_bytes()))?;
        }
    }
    Ok(scored.sums)
}
