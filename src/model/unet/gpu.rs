//! The ConditionalTemporalUnet on the GPU: weights uploaded once, the belief encoders and the
//! key/value projection of the belief tokens recorded in a per-plan graph, and every network
//! evaluation recorded once as a per-step graph that replays with one compute pass.

use std::collections::HashMap;

use super::candle::{self as tree, CandleUnet};
use super::{UnetConfig, Weights};
use crate::error::{Error, Result};
use crate::gpu::shaders::consts::flags::*;
use crate::gpu::GpuContext;
use crate::gpu::{download, scratch, upload};
use crate::kernels::nn::builder::{phase_a, transpose_a, winograd_a, Act, AttnRows, Builder, Cond, UPSAMPLE_PHASES};
use crate::kernels::nn::params::*;
use crate::kernels::nn::winograd::Tile;
use crate::kernels::nn::{GemmPath, Graph, Kernel, NnKernels, Slots, Winograd};

// ---- the network's blocks on the layer builder, each named and sized by its module in the
// tree (super::candle) ----

/// Conv1dBlock `m`: conv k (pad k/2) -> GroupNorm -> Mish (+ epilogues).
pub fn conv_block(
    bl: &mut Builder,
    m: &tree::ConvBlock,
    x: &Act,
    x2: Option<&Act>,
    cond: Option<(&Cond, &str)>,
    res: Option<&Act>,
) -> Act {
    let (cout, k) = (m.conv.weight.dims()[0], m.conv.weight.dims()[2]);
    let h = bl.conv1d(&m.conv.path, x, x2, cout, k, 1, k / 2, true, false, None);
    let out = bl.group_norm(&m.norm.path, &h, m.norm.groups, true, cond, res);
    bl.release(h);
    out
}

/// ResidualTemporalBlock `m` on concat(x, x2).
pub fn rtb(bl: &mut Builder, m: &tree::Rtb, x: &Act, x2: Option<&Act>, cond: &Cond) -> Act {
    let h = conv_block(bl, &m.block1, x, x2, Some((cond, &m.path)), None);
    let cout = h.c;
    let res = m.residual.as_ref().map(|r| bl.conv1d(&r.path, x, x2, cout, 1, 1, 0, true, false, None));
    let out = conv_block(bl, &m.block2, &h, None, None, Some(res.as_ref().unwrap_or(x)));
    bl.release(h);
    if let Some(r) = res {
        bl.release(r);
    }
    out
}

/// Residual(PreNorm(LinearAttention)) `m`.
pub fn attn_block(bl: &mut Builder, m: &tree::AttnBlock, x: &Act) -> Act {
    let n = bl.layer_norm(&m.norm.path, x);
    let out = bl.linear_attention(&m.attn.path, &n, m.attn.heads, m.attn.dim_head, Some(x));
    bl.release(n);
    out
}

/// Cross-attention `m` of x (B, mid, T) over kv (N, 2 inner); returns x + attention.
pub fn cross_attention(bl: &mut Builder, m: &tree::CrossAttention, x: &Act, kv: &wgpu::Buffer, n_tok: usize) -> Act {
    let (heads, dh) = (m.heads, m.dim_head);
    let inner = heads * dh;
    let (c, t, b) = (x.c, x.t, bl.batch);
    let q = bl.act("xattn q", t * inner, 1);
    bl.linear(&m.to_q.path, &x.buf, b * t, t, [c * t, 1, t], c, inner, &q.buf, [t * inner, inner, 1], 0, 0, None);
    let o = bl.act("xattn o", t * inner, 1);
    let rows = AttnRows {
        rows: b * t,
        keys: n_tok,
        heads,
        dh,
        q_stride: inner,
        kv_stride: 2 * inner,
        k_off: 0,
        v_off: inner,
        seq: b * t,
        kv_per_batch: 0,
        causal: false,
    };
    if !bl.attention_rows(&m.path, &rows, &q.buf, kv, &o.buf) {
        // GPUs: the workgroup-per-row kernel
        let params = XAttnParams {
            rows: u(b * t),
            keys: u(n_tok),
            heads: u(heads),
            dh: u(dh),
            scale: (dh as f64).powf(-0.5) as f32,
            ..Default::default()
        };
        let slots = Slots { src: Some(&q.buf), src2: Some(kv), ..Default::default() };
        let grid = [(b * t) as u32, heads as u32, 1];
        bl.graph.push(bl.ctx, bl.kernels, Kernel::CrossAttn, &m.path, params, slots, &o.buf, grid);
    }
    bl.release(q);
    let out = bl.act("xattn out", c, t);
    bl.linear(
        &m.to_out.path,
        &o.buf,
        b * t,
        t,
        [t * inner, inner, 1],
        inner,
        c,
        &out.buf,
        [c * t, 1, t],
        0,
        1,
        Some(&x.buf),
    );
    bl.release(o);
    out
}

/// Which forms of the block convolutions' weights [`upload_weights`] makes on the direct path:
/// the plain A^T and the Winograd filters `{weight}#wino4` and `#wino3` of every one (`All`,
/// for callers that pick per call), or for a network of `batch` x `horizon` only the form its
/// [`Builder::conv1d`] takes at each block's length under `mode`.
#[derive(Debug, Clone, Copy)]
pub enum BlockForms {
    All,
    Network { batch: usize, horizon: usize, mode: Winograd },
}

/// The sequence length a block convolution of the network runs at, by its name: level l of
/// `downs` and `ups` u (at level levels - 1 - u) at horizon / 2^l, the middle at the deepest
/// level, `final` at the horizon.
fn block_length(name: &str, horizon: usize, levels: usize) -> Option<usize> {
    let index = |rest: &str| rest.split('.').next().and_then(|i| i.parse::<usize>().ok());
    let level = if let Some(rest) = name.strip_prefix("downs.") {
        index(rest)?
    } else if let Some(rest) = name.strip_prefix("ups.") {
        (levels - 1).checked_sub(index(rest)?)?
    } else if name.starts_with("mid") {
        levels - 1
    } else if name.starts_with("final.") {
        0
    } else {
        return None;
    };
    Some(horizon >> level)
}

/// Uploads every tensor (f32) and the fused conditioning matrix `cond.weight`/`cond.bias`:
/// returns the buffers by name, each block's row offset in `cond` and its row count.
pub fn upload_weights(
    ctx: &GpuContext,
    w: &Weights,
    gemm: GemmPath,
    blocks: BlockForms,
) -> Result<(HashMap<String, wgpu::Buffer>, HashMap<String, usize>, usize)> {
    let cfg = &w.config;
    let mut bufs = HashMap::new();
    let too_big = w.tensors.iter().find(|(_, t)| (t.data.len() * 4) as u64 > ctx.max_binding());
    if let Some((n, _)) = too_big {
        return Err(Error::invalid(
            "weights",
            format!("tensor {n} is larger than one GPU binding ({} bytes)", ctx.max_binding()),
        ));
    }
    ctx.scoped("uploading network weights", || {
        for (n, t) in &w.tensors {
            let data = if gemm == GemmPath::Direct && is_matrix(n, &t.shape) {
                let transposed = n.starts_with("ups.") && n.ends_with(".3.conv.weight");
                if !transposed && t.shape.len() == 3 && t.shape[2] == crate::kernels::nn::winograd::R {
                    // the block convolutions, which this path may run by Winograd
                    let (tiles, plain) = match blocks {
                        BlockForms::All => (vec![Tile::F4, Tile::F3], true),
                        BlockForms::Network { batch, horizon, mode } => {
                            let t = block_length(n, horizon, cfg.dim_mults.len()).unwrap_or(horizon);
                            let tile = mode.tile(batch, t);
                            (tile.into_iter().collect(), tile.is_none())
                        }
                    };
                    for &tile in &tiles {
                        let name = format!("{n}{}", tile.suffix());
                        bufs.insert(name.clone(), upload(ctx, &name, &winograd_a(tile, &t.data, &t.shape)));
                    }
                    if !plain {
                        continue;
                    }
                }
                if transposed && t.shape[2] == 4 {
                    // Upsample1d, which this path runs by output parity only
                    for ((phase, _), taps) in UPSAMPLE_PHASES {
                        let name = format!("{n}#{phase}");
                        let a = upload(ctx, &name, &phase_a(&t.data, &t.shape, taps));
                        bufs.insert(name, a);
                    }
                    continue;
                }
                transpose_a(&t.data, &t.shape, transposed)
            } else {
                t.data.clone()
            };
            bufs.insert(n.clone(), upload(ctx, n, &data));
        }
    })?;
    // Every block's time bias (Linear on emb) and FiLM (Linear on Mish(emb)) as one matrix over
    // [emb, mish(emb)]: rows (out time rows, 2 out film rows) per block, zero-padded halves.
    let td = cfg.time_dim;
    let rtbs: Vec<(String, usize)> = w
        .tensors
        .iter()
        .filter(|(n, _)| n.ends_with(".time_mlp.weight"))
        .map(|(n, t)| (n.trim_end_matches(".time_mlp.weight").to_string(), t.shape[0]))
        .collect();
    let rows: usize = rtbs.iter().map(|(_, o)| 3 * o).sum();
    let mut m = vec![0f32; rows * 2 * td];
    let mut b = vec![0f32; rows];
    let mut offsets = HashMap::new();
    let mut r = 0;
    for (p, o) in &rtbs {
        offsets.insert(p.clone(), r);
        let tw = w.get(&format!("{p}.time_mlp.weight"));
        let tb = w.get(&format!("{p}.time_mlp.bias"));
        let fw = w.get(&format!("{p}.film.net.1.weight"));
        let fb = w.get(&format!("{p}.film.net.1.bias"));
        for i in 0..*o {
            m[(r + i) * 2 * td..(r + i) * 2 * td + td].copy_from_slice(&tw.data[i * td..(i + 1) * td]);
            b[r + i] = tb.data[i];
        }
        for i in 0..2 * o {
            let row = r + o + i;
            m[row * 2 * td + td..(row + 1) * 2 * td].copy_from_slice(&fw.data[i * td..(i + 1) * td]);
            b[row] = fb.data[i];
        }
        r += 3 * o;
    }
    let m = if gemm == GemmPath::Direct { transpose_a(&m, &[rows, 2 * td], false) } else { m };
    bufs.insert("cond.weight".into(), upload(ctx, "cond.weight", &m));
    bufs.insert("cond.bias".into(), upload(ctx, "cond.bias", &b));
    Ok((bufs, offsets, rows))
}

/// Weights that are the A operand of a GEMM (conv and linear weights, not norm vectors).
fn is_matrix(name: &str, shape: &[usize]) -> bool {
    name.ends_with(".weight") && shape.len() >= 2
}

/// The network for a batch of `batch` samples of `horizon` poses over an H x W belief.
pub struct GpuUnet {
    pub config: UnetConfig,
    pub batch: usize,
    pub horizon: usize,
    /// Size of the belief the encoders run on (the map box-filtered to `belief_size`).
    pub height: usize,
    pub width: usize,
    /// Size of the map the network was built for.
    pub full: (usize, usize),
    /// Per plan: belief -> belief embedding and token keys/values, then `cond_table`.
    pub encode: Graph,
    /// Per step: x (+ the step's row of `cond_table`) -> eps.
    pub step: Graph,
    /// Per plan (after the encoders, in `encode`): the conditioning rows of every diffusion
    /// step (n_timesteps x `cond_rows`), as they depend only on the step and the belief.
    cond_table: wgpu::Buffer,
    /// The conditioning of the next evaluation: one row, shared by the batch.
    cond: wgpu::Buffer,
    cond_rows: usize,
    /// Diffusion step of the next evaluation (its row of `cond_table`).
    step_k: std::cell::Cell<usize>,
    pub belief: wgpu::Buffer,
    /// The pose-feature planes of the belief (with `pose_grid`).
    pose_planes: Option<wgpu::Buffer>,
    /// Input sample (B, C, T) channels-first.
    pub x: wgpu::Buffer,
    /// Predicted noise (B, C, T) channels-first.
    pub eps: wgpu::Buffer,
    /// Bytes of the per-step graph's scratch buffers (activations, im2col), and (see
    /// [`Builder::act_bytes`]) of all the activations it writes as if none shared a buffer,
    /// against the buffers that hold them.
    pub step_scratch_bytes: u64,
    pub step_act_bytes: (u64, u64),
    _weights: HashMap<String, wgpu::Buffer>,
}

impl GpuUnet {
    pub fn new(
        ctx: &GpuContext,
        kernels: &NnKernels,
        w: &Weights,
        batch: usize,
        horizon: usize,
        height: usize,
        width: usize,
    ) -> Result<Self> {
        Self::with_tile_batch(ctx, kernels, w, batch, batch, horizon, height, width)
    }

    /// The network for `batch` trajectories whose convolutions pick their Winograd tiles as a
    /// batch of `tile_batch` would: with `tile_batch` a team's size, each team of a batch of
    /// teams gets the very sums it gets alone (the tile choice is the one batch-dependent
    /// order of sums in the step).
    #[allow(clippy::too_many_arguments)]
    pub fn with_tile_batch(
        ctx: &GpuContext,
        kernels: &NnKernels,
        w: &Weights,
        batch: usize,
        tile_batch: usize,
        horizon: usize,
        height: usize,
        width: usize,
    ) -> Result<Self> {
        let cfg = w.config.clone();
        if batch == 0 || tile_batch == 0 {
            return Err(Error::invalid("k", "the batch needs at least one trajectory"));
        }
        let div = 1usize << cfg.n_down();
        if horizon == 0 || horizon % div != 0 {
            return Err(Error::invalid("horizon", format!("{horizon} is not a positive multiple of {div}")));
        }
        if height < 2 || width < 2 {
            return Err(Error::invalid("belief", "the map must be at least 2 x 2"));
        }
        let full = (height, width);
        let (height, width) = cfg.network_dims(height, width);
        for (what, dh) in [("attn_dim_head", cfg.attn_dim_head), ("cross_dim_head", cfg.cross_dim_head)] {
            if dh > 32 || 64 % dh != 0 {
                return Err(Error::invalid(
                    "network config",
                    format!("{what} = {dh}: the kernels need a divisor of 32"),
                ));
            }
        }
        let tokens = cfg.token_grid * cfg.token_grid;
        if tokens > 2048 {
            return Err(Error::invalid("network config", format!("{tokens} belief tokens; at most 2048")));
        }
        let forms = BlockForms::Network { batch: tile_batch, horizon, mode: kernels.winograd };
        let (wbufs, offsets, cond_rows) = upload_weights(ctx, w, kernels.gemm, forms)?;
        // the module tree names and sizes every layer
        let (net, _) = CandleUnet::skeleton(&cfg)?;
        let td = cfg.time_dim;
        let bd = cfg.belief_dim;
        let (b, t) = (batch, horizon);
        // one conditioning row per diffusion step: the time embedding of the step and the
        // belief embedding, through time_mlp, context_proj and every block's time_mlp / FiLM
        let steps = cfg.n_timesteps;
        let belief = scratch(ctx, "belief", cfg.belief_planes() * height * width);
        let ctxin = scratch(ctx, "ctxin", steps * (td + bd));
        let kv = scratch(ctx, "kv", tokens * 2 * cfg.cross_heads * cfg.cross_dim_head);

        // ---- per-plan encoders ----
        let mut eb = Builder::new(ctx, kernels, &wbufs, 1);
        let conv2d_stack = |eb: &mut Builder, convs: &[tree::Conv2dMish]| {
            let (mut h, mut hh, mut ww, mut c) = (belief.clone(), height, width, cfg.belief_planes());
            for m in convs {
                let co = m.weight.dims()[0];
                let (o, a, bb) = eb.conv2d_mish(&m.path, &h, c, hh, ww, co);
                (h, hh, ww, c) = (o, a, bb, co);
            }
            (h, hh, ww, c)
        };
        let (h, hh, ww, c) = conv2d_stack(&mut eb, &net.belief_encoder.convs);
        let pooled = eb.pool("belief pool", &h, c, hh, ww, 1, false);
        // the same embedding for every step's row (x row stride 0), into ctxin[:, td..]
        let out = &net.belief_encoder.out.path;
        eb.linear(out, &pooled, steps, 1, [0, 0, 1], c, bd, &ctxin, [td + bd, 0, 1], td, EPI_BIAS, None);
        let (h, hh, ww, c) = conv2d_stack(&mut eb, &net.belief_token_encoder.convs);
        let g = cfg.token_grid;
        let toks = eb.pool("token pool", &h, c, hh, ww, g, true);
        let inner = cfg.cross_heads * cfg.cross_dim_head;
        eb.linear(
            &net.mid_cross_attn.to_kv.path,
            &toks,
            tokens,
            1,
            [c, 0, 1],
            c,
            2 * inner,
            &kv,
            [2 * inner, 0, 1],
            0,
            0,
            None,
        );
        // the conditioning table: row k for diffusion step k
        let te = scratch(ctx, "time emb", steps * td);
        eb.graph.push(
            ctx,
            kernels,
            Kernel::TimeEmb,
            "time emb",
            TimeEmbParams { batch: u(steps), dim: u(td), k0: 0.0, dk: 1.0 },
            Slots::default(),
            &te,
            [Kernel::TimeEmb.groups(steps * td), 1, 1],
        );
        let h1 = scratch(ctx, "time hidden", steps * 4 * td);
        let s = steps;
        let (t1, t3, cp) = (&net.time_mlp.0.path, &net.time_mlp.1.path, &net.context_proj.path);
        eb.linear(t1, &te, s, 1, [td, 0, 1], td, 4 * td, &h1, [4 * td, 0, 1], 0, EPI_BIAS | EPI_MISH, None);
        eb.linear(t3, &h1, s, 1, [4 * td, 0, 1], 4 * td, td, &ctxin, [td + bd, 0, 1], 0, EPI_BIAS, None);
        let emb2 = scratch(ctx, "emb, mish(emb)", steps * 2 * td);
        eb.linear(cp, &ctxin, s, 1, [td + bd, 0, 1], td + bd, td, &emb2, [2 * td, 0, 1], 0, EPI_BIAS, None);
        eb.linear(cp, &ctxin, s, 1, [td + bd, 0, 1], td + bd, td, &emb2, [2 * td, 0, 1], td, EPI_BIAS | EPI_MISH, None);
        let cond_table = scratch(ctx, "cond table", steps * cond_rows);
        eb.linear(
            "cond",
            &emb2,
            s,
            1,
            [2 * td, 0, 1],
            2 * td,
            cond_rows,
            &cond_table,
            [cond_rows, 0, 1],
            0,
            EPI_BIAS,
            None,
        );
        let encode = eb.graph;
        ctx.check_oversize("belief", &format!("a {} x {} map", full.0, full.1), "give a smaller map")?;

        // ---- per-step network ----
        let mut sb = Builder::new(ctx, kernels, &wbufs, b);
        sb.tile_batch = tile_batch;
        // the step's row of the table, copied in by `record`, serves every batch row
        let cond = Cond { buf: scratch(ctx, "cond", cond_rows), row_stride: 0, offsets };

        let x = Act { buf: scratch(ctx, "x", b * cfg.transition_dim * t), c: cfg.transition_dim, t };
        // with pose features, the first op writes the network's input: x and, beside each pose,
        // its features read from the planes that `set_belief` uploads
        let pose = (cfg.pose_grid > 0).then(|| {
            let (gh, gw) = crate::map::reduced_dims(full.0, full.1, cfg.pose_grid);
            let planes = scratch(ctx, "pose planes", super::pose::COUNT * gh * gw);
            let cin = cfg.input_dim();
            let input = Act { buf: scratch(ctx, "x and pose features", b * cin * t), c: cin, t };
            let prm = PoseFeatParams {
                batch: u(b),
                t: u(t),
                c: u(cfg.transition_dim),
                f: u(super::pose::COUNT),
                gh: u(gh),
                gw: u(gw),
                ..Default::default()
            };
            let grid = [Kernel::PoseFeat.groups(b * cin * t), 1, 1];
            let slots = Slots::pose_features(&x.buf, &planes);
            sb.graph.push(ctx, kernels, Kernel::PoseFeat, "pose features", prm, slots, &input.buf, grid);
            (planes, input)
        });
        // each activation is released once the last op that reads it is recorded, so later
        // layers reuse its buffer; `kept` marks an h that must outlive its replacement (the
        // input x, and each skip until ups reads it)
        let mut h = pose.as_ref().map_or_else(|| x.clone(), |p| p.1.clone());
        let mut kept = true;
        let advance = |sb: &Builder, h: &mut Act, kept: &mut bool, next: Act| {
            let old = std::mem::replace(h, next);
            if !std::mem::replace(kept, false) {
                sb.release(old);
            }
        };
        let mut skips = Vec::new();
        for (l, d) in net.downs.iter().enumerate() {
            let n = rtb(&mut sb, &d.rtb0, &h, None, &cond);
            advance(&sb, &mut h, &mut kept, n);
            let n = rtb(&mut sb, &d.rtb1, &h, None, &cond);
            advance(&sb, &mut h, &mut kept, n);
            let n = attn_block(&mut sb, &d.attn, &h);
            advance(&sb, &mut h, &mut kept, n);
            // the level-0 skip is never read: only levels 1.. are concatenated on the way up
            if l > 0 {
                skips.push(h.clone());
                kept = true;
            }
            if let Some(down) = &d.down {
                let n = sb.conv1d(&down.path, &h, None, h.c, 3, 2, 1, true, false, None);
                advance(&sb, &mut h, &mut kept, n);
            }
        }
        let n = rtb(&mut sb, &net.mid1, &h, None, &cond);
        advance(&sb, &mut h, &mut kept, n);
        let n = cross_attention(&mut sb, &net.mid_cross_attn, &h, &kv, tokens);
        advance(&sb, &mut h, &mut kept, n);
        let n = attn_block(&mut sb, &net.mid_attn, &h);
        advance(&sb, &mut h, &mut kept, n);
        let n = rtb(&mut sb, &net.mid2, &h, None, &cond);
        advance(&sb, &mut h, &mut kept, n);
        for u in &net.ups {
            let skip = skips.pop().expect("one skip per level below the top");
            let n = rtb(&mut sb, &u.rtb0, &h, Some(&skip), &cond);
            advance(&sb, &mut h, &mut kept, n);
            sb.release(skip);
            let n = rtb(&mut sb, &u.rtb1, &h, None, &cond);
            advance(&sb, &mut h, &mut kept, n);
            let n = attn_block(&mut sb, &u.attn, &h);
            advance(&sb, &mut h, &mut kept, n);
            let n = sb.conv1d(&u.up.path, &h, None, h.c, 4, 2, 1, true, true, None);
            advance(&sb, &mut h, &mut kept, n);
        }
        let n = conv_block(&mut sb, &net.final_block, &h, None, None, None);
        advance(&sb, &mut h, &mut kept, n);
        let eps = sb.conv1d(&net.final_conv.path, &h, None, cfg.transition_dim, 1, 1, 0, true, false, None);
        sb.release(h);
        let (step_scratch_bytes, step_act_bytes) = (sb.scratch_bytes(), sb.act_bytes());
        tracing::debug!(step_scratch_bytes, ?step_act_bytes, "per-step buffers");
        ctx.check_oversize(
            "horizon",
            &format!("{b} trajectories of {t} poses"),
            "plan fewer drones or a shorter horizon",
        )?;
        ctx.check()?;
        Ok(GpuUnet {
            config: w.config.clone(),
            batch: b,
            horizon: t,
            height,
            width,
            full,
            encode,
            step: sb.graph,
            cond_table,
            cond: cond.buf,
            cond_rows,
            step_k: Default::default(),
            belief,
            pose_planes: pose.map(|p| p.0),
            x: x.buf,
            eps: eps.buf,
            step_scratch_bytes,
            step_act_bytes,
            _weights: wbufs,
        })
    }

    /// Uploads the belief (NaN as 0) and runs the encoders; once per plan.
    /// The belief is the map the network was built for; it is box-filtered to the config's
    /// `belief_size` here.
    pub fn set_belief(&self, ctx: &GpuContext, kernels: &NnKernels, belief: &[f32]) -> Result<()> {
        let (fh, fw) = self.full;
        if belief.len() != fh * fw {
            return Err(Error::invalid(
                "belief",
                format!("{} cells given, the network was built for {}", belief.len(), fh * fw),
            ));
        }
        let clean: Vec<f32> = belief.iter().map(|v| if v.is_finite() { *v } else { 0.0 }).collect();
        if let (Some(buf), Some(maps)) = (&self.pose_planes, self.config.pose_maps(&clean, fh, fw)) {
            ctx.queue.write_buffer(buf, 0, bytemuck::cast_slice(&maps.data));
        }
        let (clean, _, _) = self.config.network_belief(&clean, fh, fw);
        ctx.queue.write_buffer(&self.belief, 0, bytemuck::cast_slice(&clean));
        ctx.scoped("belief encoders", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            self.encode.record(kernels, &mut enc, 0..self.encode.ops.len());
            ctx.queue.submit([enc.finish()]);
        })
    }

    /// Sets the diffusion step of the next evaluation (0 = least noisy, below n_timesteps).
    pub fn set_step(&self, k: usize) -> Result<()> {
        if k >= self.config.n_timesteps {
            return Err(Error::invalid(
                "step",
                format!("{k} is beyond the network's {} diffusion steps", self.config.n_timesteps),
            ));
        }
        self.step_k.set(k);
        Ok(())
    }

    /// Records one network evaluation (x -> eps) into `enc`: the step's conditioning row, then
    /// the network.
    pub fn record(&self, kernels: &NnKernels, enc: &mut wgpu::CommandEncoder) {
        self.record_cond(enc);
        self.step.record(kernels, enc, 0..self.step.ops.len());
    }

    /// Records the copy of the step's conditioning row, which [`Self::step`] reads.
    pub fn record_cond(&self, enc: &mut wgpu::CommandEncoder) {
        let row = (self.cond_rows * 4) as u64;
        enc.copy_buffer_to_buffer(&self.cond_table, self.step_k.get() as u64 * row, &self.cond, 0, row);
    }

    /// One evaluation on a (B, T, C) sample at step k (tests, `denoise`): uploads, runs, reads back
    /// (B, T, C).
    pub fn denoise(&self, ctx: &GpuContext, kernels: &NnKernels, sample: &[f32], k: usize) -> Result<Vec<f32>> {
        let (b, t, c) = (self.batch, self.horizon, self.config.transition_dim);
        if sample.len() != b * t * c {
            return Err(Error::invalid("sample", format!("{} values given, ({b}, {t}, {c}) expected", sample.len())));
        }
        ctx.queue.write_buffer(&self.x, 0, bytemuck::cast_slice(&to_channels_first(sample, b, t, c)));
        self.set_step(k)?;
        ctx.scoped("network evaluation", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            self.record(kernels, &mut enc);
            ctx.queue.submit([enc.finish()]);
        })?;
        let out = download(ctx, &self.eps, b * c * t)?;
        Ok(to_time_major(&out, b, t, c))
    }

    /// FLOPs of one evaluation (2 per multiply-add) of the convolutions, projections and
    /// attention products, the terms that dominate; for the FLOP/s of `bench unet`. The
    /// convolutions count as direct sums, also where the direct path runs them by Winograd
    /// (2.5x fewer multiply-adds), so its FLOP/s is an effective rate.
    pub fn flops_per_step(&self) -> f64 {
        let cfg = &self.config;
        let dims = cfg.dims();
        let (b, mut t) = (self.batch as f64, self.horizon as f64);
        let conv = |ci: usize, co: usize, k: usize, t: f64| 2.0 * (ci * co * k) as f64 * t;
        let hidden = cfg.attn_heads * cfg.attn_dim_head;
        let attn = |c: usize, t: f64| {
            conv(c, 3 * hidden, 1, t) + conv(hidden, c, 1, t) + 4.0 * (hidden * cfg.attn_dim_head) as f64 * t
        };
        let rtb = |ci: usize, co: usize, t: f64| {
            conv(ci, co, 5, t) + conv(co, co, 5, t) + if ci != co { conv(ci, co, 1, t) } else { 0.0 }
        };
        let mut f = 0.0;
        let levels = dims.len() - 1;
        for l in 0..levels {
            let (i, o) = (if l == 0 { cfg.input_dim() } else { dims[l] }, dims[l + 1]);
            f += rtb(i, o, t) + rtb(o, o, t) + attn(o, t);
            if l + 1 < levels {
                t /= 2.0;
                f += conv(o, o, 3, t);
            }
        }
        let mid = cfg.mid_dim();
        let inner = cfg.cross_heads * cfg.cross_dim_head;
        let ntok = (cfg.token_grid * cfg.token_grid) as f64;
        f += 2.0 * rtb(mid, mid, t)
            + attn(mid, t)
            + 2.0 * (mid * inner) as f64 * t * 2.0
            + 4.0 * ntok * inner as f64 * t;
        for l in (1..levels).rev() {
            let (i, o) = (dims[l], dims[l + 1]);
            f += rtb(2 * o, i, t) + rtb(i, i, t) + attn(i, t);
            f += conv(i, i, 4, 2.0 * t) / 2.0;
            t *= 2.0;
        }
        f += conv(cfg.dim, cfg.dim, 5, t) + conv(cfg.dim, cfg.transition_dim, 1, t);
        f * b
    }
}

/// (B, T, C) -> (B, C, T).
pub fn to_channels_first(x: &[f32], b: usize, t: usize, c: usize) -> Vec<f32> {
    let mut out = vec![0f32; x.len()];
    for bi in 0..b {
        for ti in 0..t {
            for ci in 0..c {
                out[(bi * c + ci) * t + ti] = x[(bi * t + ti) * c + ci];
            }
        }
    }
    out
}

/// (B, C, T) -> (B, T, C).
pub fn to_time_major(x: &[f32], b: usize, t: usize, c: usize) -> Vec<f32> {
    let mut out = vec![0f32; x.len()];
    for bi in 0..b {
        for ci in 0..c {
            for ti in 0..t {
                out[(bi * t + ti) * c + ci] = x[(bi * c + ci) * t + ti];
            }
        }
    }
    out
}
