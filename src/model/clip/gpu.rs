//! CLIP's vision and text towers on the GPU, recorded once per batch shape with the network
//! layer kernels (GEMMs, row LayerNorm, fused multi-head attention, embeddings, pooling).

use std::collections::HashMap;
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::gpu::shaders::consts::flags::*;
use crate::gpu::GpuContext;
use crate::gpu::{download, upload, Engine};
use crate::kernels::nn::builder::{transpose_a, AttnRows, Builder};
use crate::kernels::nn::params::*;
use crate::kernels::nn::{GemmPath, Graph, Kernel, NnKernels, Slots};
use crate::model::clip::{Act, ClipPaths, ClipWeights, LayerPaths, TowerPaths};
use crate::model::tensors::Tensor;

/// Uploads the CLIP tensors: GEMM weights transposed for the direct path, the patch embedding
/// always as a GEMM operand (it runs through im2col on every path), and each layer's q, k and
/// v projections as one stacked `qkv_proj` (see [`fuse_qkv`]) instead of three.
fn upload_clip(
    ctx: &GpuContext,
    w: &ClipWeights,
    paths: &ClipPaths,
    gemm: GemmPath,
) -> Result<HashMap<String, wgpu::Buffer>> {
    let layers: Vec<&LayerPaths> = paths.text.layers.iter().chain(&paths.vision.layers).collect();
    let mut fused = fuse_qkv(w, &layers);
    if let Some(last) = paths.vision.layers.last() {
        fused.extend(value_head(w, last)?);
    }
    let parts: std::collections::HashSet<String> = layers
        .iter()
        .flat_map(|l| [&l.q_proj, &l.k_proj, &l.v_proj])
        .flat_map(|p| [format!("{p}.weight"), format!("{p}.bias")])
        .collect();
    let tensors: Vec<(&String, &Tensor)> =
        fused.iter().map(|(n, t)| (n, t)).chain(w.tensors.iter().filter(|(n, _)| !parts.contains(*n))).collect();
    // checked on what is uploaded: a stacked qkv_proj is three times a projection
    if let Some((n, _)) = tensors.iter().find(|(_, t)| (t.data.len() * 4) as u64 > ctx.max_binding()) {
        return Err(Error::invalid("clip", format!("tensor {n} is larger than one GPU binding")));
    }
    let mut bufs = HashMap::new();
    ctx.scoped("uploading CLIP weights", || {
        for (n, t) in tensors {
            let linear = t.shape.len() == 2 && !n.contains("embedding");
            let data = if n == paths.patch_embedding || (linear && gemm == GemmPath::Direct) {
                transpose_a(&t.data, &t.shape, false)
            } else {
                t.data.clone()
            };
            bufs.insert(n.clone(), upload(ctx, n, &data));
        }
    })?;
    Ok(bufs)
}

/// Each attention layer's q, k and v projections stacked into one `self_attn.qkv_proj`
/// (weight (3 D, D), bias (3 D)), so that one GEMM (and one im2col) makes the q | k | v rows.
fn fuse_qkv(w: &ClipWeights, layers: &[&LayerPaths]) -> Vec<(String, Tensor)> {
    let mut out = Vec::new();
    for l in layers {
        for part in ["weight", "bias"] {
            let mut shape = Vec::new();
            let mut data = Vec::new();
            for p in [&l.q_proj, &l.k_proj, &l.v_proj] {
                let t = &w.tensors[&format!("{p}.{part}")];
                shape = t.shape.clone();
                data.extend_from_slice(&t.data);
            }
            shape[0] *= 3;
            out.push((format!("{}.{part}", l.qkv_proj), Tensor { shape, data }));
        }
    }
    out
}

/// The vision tower's dense head: the last layer's value path, out_proj(v_proj(x)), as one
/// linear layer (weight W_out W_v, bias W_out b_v + b_out) on that layer's normed input.
pub const VALUE_HEAD: &str = "vision_model.value_head";

fn value_head(w: &ClipWeights, last: &LayerPaths) -> Result<Vec<(String, Tensor)>> {
    let dev = candle_core::Device::Cpu;
    let ce = |e: candle_core::Error| Error::invalid("clip", format!("folding the value head: {e}"));
    let get = |p: &str, part: &str| super::candle::candle_tensor(&w.tensors[&format!("{p}.{part}")], &dev).map_err(ce);
    let (wv, bv) = (get(&last.v_proj, "weight")?, get(&last.v_proj, "bias")?);
    let (wo, bo) = (get(&last.out_proj, "weight")?, get(&last.out_proj, "bias")?);
    let d = bv.dim(0).map_err(ce)?;
    // out_proj(v_proj(x)) = W_out (W_v x + b_v) + b_out
    let weight = wo.matmul(&wv).map_err(ce)?;
    let bias =
        (wo.matmul(&bv.reshape((d, 1)).map_err(ce)?).map_err(ce)?.flatten_all().map_err(ce)? + bo).map_err(ce)?;
    let data = |t: candle_core::Tensor| t.flatten_all().and_then(|t| t.to_vec1::<f32>()).map_err(ce);
    Ok(vec![
        (format!("{VALUE_HEAD}.weight"), Tensor { shape: vec![d, d], data: data(weight)? }),
        (format!("{VALUE_HEAD}.bias"), Tensor { shape: vec![d], data: data(bias)? }),
    ])
}

/// One tower's recorded graph for a fixed batch.
pub struct Tower {
    pub graph: Graph,
    /// Input: pixels (B, C, S, S) or token ids (B, L) as f32.
    pub input: wgpu::Buffer,
    /// Rows to pool (as f32 indices into the B L token rows), written per batch for text.
    pub pool_idx: wgpu::Buffer,
    /// Output (B, projection_dim), not normalised.
    pub out: wgpu::Buffer,
    /// The vision tower built with [`GpuClip::vision_dense`]: every token's projected value
    /// path (B L, projection_dim), the class token's rows included, not normalised.
    pub dense: Option<wgpu::Buffer>,
    pub batch: usize,
    pub seq: usize,
    /// Bytes of the tower's activation and scratch buffers (weights not counted).
    pub scratch_bytes: u64,
    /// Whether the last encoder layer runs for the pooled rows only (the vision tower on the
    /// attention-rows kernels).
    pub pooled_last_layer: bool,
}

pub struct GpuClip {
    pub weights: ClipWeights,
    paths: ClipPaths,
    bufs: HashMap<String, wgpu::Buffer>,
    kernels: Arc<NnKernels>,
}

fn act_flag(a: Act) -> u32 {
    match a {
        Act::QuickGelu => EPI_QUICK_GELU,
        Act::Gelu => EPI_GELU,
    }
}

/// The second half of an encoder layer.
struct Mlp {
    d: usize,
    ff: usize,
    act: Act,
    eps: f64,
}

impl Mlp {
    /// h = m + fc2(act(fc1(norm2(m)))) with m = h + out_proj(a), for `rows` rows; the
    /// scratch buffers (m, the normed rows, the MLP's hidden rows) hold at least as many rows.
    fn record(
        &self,
        bl: &mut Builder,
        l: &LayerPaths,
        a: &wgpu::Buffer,
        h: &wgpu::Buffer,
        rows: usize,
        scratch: [&wgpu::Buffer; 3],
    ) {
        let Mlp { d, ff, act, eps } = *self;
        let [mid, normed, f] = scratch;
        bl.linear(&l.out_proj, a, rows, 1, [d, 0, 1], d, d, mid, [d, 0, 1], 0, EPI_BIAS, Some(h));
        bl.layer_norm_rows_into(&l.layer_norm2, mid, rows, d, eps, normed);
        bl.linear(&l.fc1, normed, rows, 1, [d, 0, 1], d, ff, f, [ff, 0, 1], 0, EPI_BIAS | act_flag(act), None);
        bl.linear(&l.fc2, f, rows, 1, [ff, 0, 1], ff, d, h, [d, 0, 1], 0, EPI_BIAS, Some(mid));
    }
}

/// dst[i] = src[idx[i]] for `n` rows of `width` values (idx as f32 row indices).
#[allow(clippy::too_many_arguments)]
fn gather_rows(
    bl: &mut Builder,
    kernels: &NnKernels,
    label: &str,
    src: &wgpu::Buffer,
    idx: &wgpu::Buffer,
    n: usize,
    width: usize,
    dst: &wgpu::Buffer,
) {
    let params = GatherParams { rows: u(n), d: u(width), ..Default::default() };
    let slots = Slots::gather(src, idx);
    let grid = [Kernel::Gather.groups(n * width), 1, 1];
    bl.graph.push(bl.ctx, kernels, Kernel::Gather, label, params, slots, dst, grid);
}

impl GpuClip {
    /// The towers on the engine's network kernels.
    pub fn new(engine: &Engine, weights: ClipWeights) -> Result<Self> {
        Self::with_kernels(&engine.ctx, weights, engine.kernels::<NnKernels>()?)
    }

    /// The towers with the GEMM path (and with it the attention kernel) forced; tests run both.
    pub fn with_gemm(ctx: &GpuContext, weights: ClipWeights, gemm: GemmPath) -> Result<Self> {
        Self::with_kernels(ctx, weights, Arc::new(NnKernels::new(ctx)?.with_gemm(gemm)))
    }

    /// The towers on given kernels (tests: the plain twins of the subgroup kernels).
    pub fn with_kernels(ctx: &GpuContext, weights: ClipWeights, kernels: Arc<NnKernels>) -> Result<Self> {
        let paths = ClipPaths::new(&weights.config);
        let bufs = upload_clip(ctx, &weights, &paths, kernels.gemm)?;
        Ok(GpuClip { weights, paths, bufs, kernels })
    }

    pub fn kernels(&self) -> &NnKernels {
        &self.kernels
    }

    /// The encoder layers of `tower` on x (rows = B L, D). Returns the last hidden states,
    /// (B L, D), or, where `pool` is given (the row of each batch element that the tower
    /// pools, as f32 indices into the B L rows) and attention is not causal, only the pooled
    /// rows, (B, D), and true: the last layer then takes the keys and values of every token
    /// but runs its attention, projection and MLP for those B rows alone, which is all the
    /// pooled output depends on (about 1 / 12 of ViT-B/32's work; [`Self::vision`]).
    #[allow(clippy::too_many_arguments)]
    fn encoder(
        &self,
        bl: &mut Builder,
        tower: &TowerPaths,
        x: wgpu::Buffer,
        batch: usize,
        seq: usize,
        d: usize,
        ff: usize,
        heads: usize,
        act: Act,
        eps: f64,
        causal: bool,
        pool: Option<&wgpu::Buffer>,
        dense: Option<&wgpu::Buffer>,
    ) -> (wgpu::Buffer, bool) {
        let rows = batch * seq;
        let ctx = bl.ctx;
        let h = x;
        let dh = d / heads;
        // One set of buffers serves every layer (the graph runs its dispatches in order): the
        // layer's input and output share `h`, the residual after attention lives in `mid`.
        let normed = bl.scratch("layer norm", rows * d);
        let qkv = bl.scratch("qkv", rows * 3 * d);
        let a = bl.scratch("attn", rows * d);
        let mid = bl.scratch("residual", rows * d);
        let f = bl.scratch("mlp", rows * ff);
        let shape = AttnRows {
            rows,
            keys: seq,
            heads,
            dh,
            q_stride: 3 * d,
            kv_stride: 3 * d,
            k_off: d,
            v_off: 2 * d,
            seq,
            kv_per_batch: seq,
            causal,
        };
        // the pooled rows' queries: one row per batch element, its keys those of its own
        let pooled_shape = AttnRows { rows: batch, seq: 1, ..shape };
        let pool = pool.filter(|_| !causal && bl.attention_rows_fit(&pooled_shape));
        let mlp = Mlp { d, ff, act, eps };
        let layers = tower.layers.len();
        for (l, lp) in tower.layers.iter().enumerate() {
            let p = &lp.path;
            bl.layer_norm_rows_into(&lp.layer_norm1, &h, rows, d, eps, &normed);
            if let (Some(out), true) = (dense, l + 1 == layers) {
                // read before the layer's MLP reuses `normed`
                bl.linear(VALUE_HEAD, &normed, rows, 1, [d, 0, 1], d, d, out, [d, 0, 1], 0, EPI_BIAS, None);
            }
            bl.linear(&lp.qkv_proj, &normed, rows, 1, [d, 0, 1], d, 3 * d, &qkv, [3 * d, 0, 1], 0, EPI_BIAS, None);
            if let (Some(idx), true) = (pool, l + 1 == layers) {
                let qp = bl.scratch("pooled qkv", batch * 3 * d);
                gather_rows(bl, &self.kernels, "pooled qkv", &qkv, idx, batch, 3 * d, &qp);
                let hp = bl.scratch("pooled hidden", batch * d);
                gather_rows(bl, &self.kernels, "pooled hidden", &h, idx, batch, d, &hp);
                let ap = bl.scratch("pooled attn", batch * d);
                let fits = bl.attention_rows(p, &pooled_shape, &qp, &qkv, &ap);
                assert!(fits, "attention_rows_fit was checked above");
                mlp.record(bl, lp, &ap, &hp, batch, [&mid, &normed, &f]);
                return (hp, true);
            }
            if !bl.attention_rows(p, &shape, &qkv, &qkv, &a) {
                let params = MhaParams {
                    rows: u(rows),
                    l: u(seq),
                    heads: u(heads),
                    dh: u(dh),
                    scale: (dh as f64).powf(-0.5) as f32,
                    causal: u(causal as usize),
                    ..Default::default()
                };
                let slots = Slots { src: Some(&qkv), ..Default::default() };
                bl.graph.push(
                    ctx,
                    &self.kernels,
                    Kernel::Mha,
                    p,
                    params,
                    slots,
                    &a,
                    [rows.div_ceil(crate::gpu::shaders::consts::nn_mha::ROWS as usize) as u32, heads as u32, 1],
                );
            }
            mlp.record(bl, lp, &a, &h, rows, [&mid, &normed, &f]);
        }
        (h, false)
    }

    /// The token embeddings (B L, D) of `tower` (nn_embed in `mode`): its table (the class
    /// embedding, or the token table indexed by `src`) plus its position embeddings.
    fn embeddings(
        &self,
        bl: &mut Builder,
        tower: &TowerPaths,
        src: &wgpu::Buffer,
        mode: u32,
        seq: usize,
        d: usize,
    ) -> wgpu::Buffer {
        let batch = bl.batch;
        let x = bl.scratch("embeddings", batch * seq * d);
        let params = EmbedParams { batch: u(batch), l: u(seq), d: u(d), mode };
        let slots = Slots::embed(src, &self.bufs[&tower.table], &self.bufs[&tower.position_embedding]);
        let groups = [Kernel::Embed.groups(batch * seq * d), 1, 1];
        bl.graph.push(
            bl.ctx,
            &self.kernels,
            Kernel::Embed,
            &format!("{} embeddings", tower.path),
            params,
            slots,
            &x,
            groups,
        );
        x
    }

    /// The vision tower for `batch` images of (C, S, S), CLIP-normalised pixels.
    pub fn vision(&self, ctx: &GpuContext, batch: usize) -> Result<Tower> {
        self.vision_with(ctx, batch, false)
    }

    /// The vision tower that also gives every patch token's embedding through the last
    /// layer's value path (MaskCLIP's dense features: the attention, the residual and the MLP
    /// of the last layer left out), then the final norm and projection: [`Tower::dense`].
    pub fn vision_dense(&self, ctx: &GpuContext, batch: usize) -> Result<Tower> {
        self.vision_with(ctx, batch, true)
    }

    fn vision_with(&self, ctx: &GpuContext, batch: usize, dense: bool) -> Result<Tower> {
        let cfg = &self.weights.config;
        let v = &cfg.vision_config;
        let mut bl = Builder::new(ctx, &self.kernels, &self.bufs, batch);
        let (d, s, p, c) = (v.hidden_size, v.image_size, v.patch_size, v.num_channels);
        let np = cfg.num_patches();
        let seq = np + 1;
        let pixels = bl.scratch("pixels", batch * c * s * s);
        let patches = bl.scratch("patches", batch * np * d);
        let g =
            Im2colParams { mode: IM2COL_PATCHES, patch_c: u(c), patch_s: u(s), patch_p: u(p), ..Default::default() };
        let pw = self.bufs.get(self.paths.patch_embedding).expect("checked at load");
        bl.direct_with(
            "patch_embedding",
            g,
            &pixels,
            None,
            pw,
            d,
            batch * np,
            c * p * p,
            1,
            [d, 0, 1],
            0,
            0,
            None,
            None,
            &patches,
        );
        let x = self.embeddings(&mut bl, &self.paths.vision, &patches, EMBED_VISION, seq, d);
        let eps = v.layer_norm_eps;
        let h = bl.layer_norm_rows(self.paths.pre_layrnorm, &x, batch * seq, d, eps);
        // the class token of each image
        let idx: Vec<f32> = (0..batch).map(|b| (b * seq) as f32).collect();
        let pool_idx = upload(ctx, "pool idx", &idx);
        let values = dense.then(|| bl.scratch("values", batch * seq * d));
        let (h, pooled) = self.encoder(
            &mut bl,
            &self.paths.vision,
            h,
            batch,
            seq,
            d,
            v.intermediate_size,
            v.num_attention_heads,
            v.hidden_act,
            eps,
            false,
            Some(&pool_idx),
            values.as_ref(),
        );
        let out = self.pool_project(&mut bl, &h, (!pooled).then_some(&pool_idx), batch, d, &self.paths.vision, eps);
        let dense = values.map(|v| {
            let rows = batch * seq;
            let normed = bl.layer_norm_rows(&self.paths.vision.final_norm, &v, rows, d, eps);
            let pd = cfg.projection_dim;
            let out = bl.scratch("dense embedding", rows * pd);
            bl.linear(self.paths.vision.projection, &normed, rows, 1, [d, 0, 1], d, pd, &out, [pd, 0, 1], 0, 0, None);
            out
        });
        let scratch_bytes = bl.scratch_bytes();
        Ok(Tower {
            graph: bl.graph,
            input: pixels,
            pool_idx,
            out,
            dense,
            batch,
            seq,
            scratch_bytes,
            pooled_last_layer: pooled,
        })
    }

    /// The text tower for `batch` token sequences of length `seq` (<= max positions).
    pub fn text(&self, ctx: &GpuContext, batch: usize, seq: usize) -> Result<Tower> {
        let cfg = &self.weights.config;
        let t = &cfg.text_config;
        if seq == 0 || seq > t.max_position_embeddings {
            return Err(Error::invalid(
                "text",
                format!("{seq} tokens; the model takes 1 to {}", t.max_position_embeddings),
            ));
        }
        let mut bl = Builder::new(ctx, &self.kernels, &self.bufs, batch);
        let d = t.hidden_size;
        let ids = bl.scratch("token ids", batch * seq);
        let x = self.embeddings(&mut bl, &self.paths.text, &ids, EMBED_TEXT, seq, d);
        let eps = t.layer_norm_eps;
        // causal: the end token's row depends on its position, so every row runs to the end
        let (h, _) = self.encoder(
            &mut bl,
            &self.paths.text,
            x,
            batch,
            seq,
            d,
            t.intermediate_size,
            t.num_attention_heads,
            t.hidden_act,
            eps,
            true,
            None,
            None,
        );
        let pool_idx = bl.scratch("pool idx", batch);
        let out = self.pool_project(&mut bl, &h, Some(&pool_idx), batch, d, &self.paths.text, eps);
        let scratch_bytes = bl.scratch_bytes();
        Ok(Tower {
            graph: bl.graph,
            input: ids,
            pool_idx,
            out,
            dense: None,
            batch,
            seq,
            scratch_bytes,
            pooled_last_layer: false,
        })
    }

    /// The final norm and projection of the pooled rows: h[idx] where `idx` is given, else h
    /// is already the (B, D) pooled rows.
    #[allow(clippy::too_many_arguments)]
    fn pool_project(
        &self,
        bl: &mut Builder,
        h: &wgpu::Buffer,
        idx: Option<&wgpu::Buffer>,
        batch: usize,
        d: usize,
        tower: &TowerPaths,
        eps: f64,
    ) -> wgpu::Buffer {
        let gathered;
        let pooled = match idx {
            Some(idx) => {
                gathered = bl.scratch("pooled", batch * d);
                gather_rows(bl, &self.kernels, "pool", h, idx, batch, d, &gathered);
                &gathered
            }
            None => h,
        };
        let normed = bl.layer_norm_rows(&tower.final_norm, pooled, batch, d, eps);
        let pd = self.weights.config.projection_dim;
        let out = bl.scratch("embedding", batch * pd);
        bl.linear(tower.projection, &normed, batch, 1, [d, 0, 1], d, pd, &out, [pd, 0, 1], 0, 0, None);
        out
    }

    /// A graph that crops `tower.batch` windows of side `win` at the origins in `origins`
    /// (2 f32 each) out of `image` (H x W x 3, 0..255) into the vision tower's input.
    pub fn crops(
        &self,
        ctx: &GpuContext,
        image: &wgpu::Buffer,
        h: usize,
        w: usize,
        win: usize,
        origins: &wgpu::Buffer,
        tower: &Tower,
    ) -> Graph {
        let s = self.weights.config.vision_config.image_size;
        let mut g = Graph::new(ctx);
        let params =
            CropsParams { batch: u(tower.batch), h: u(h), w: u(w), win: u(win), s: u(s), ..Default::default() };
        let slots = Slots::crops(image, origins);
        g.push(
            ctx,
            &self.kernels,
            Kernel::Crops,
            "crops",
            params,
            slots,
            &tower.input,
            [Kernel::Crops.groups(s * s), 3, tower.batch as u32],
        );
        g
    }

    /// Crops (already recorded in `crops`) then the vision tower, one submit; embeddings back.
    pub fn embed_crops(&self, ctx: &GpuContext, crops: &Graph, tower: &Tower) -> Result<Vec<f32>> {
        ctx.scoped("CLIP crops", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            crops.record(&self.kernels, &mut enc, 0..crops.ops.len());
            ctx.queue.submit([enc.finish()]);
        })?;
        self.run(ctx, tower)
    }

    /// As [`Self::embed_crops`], with the dense embeddings of a [`Self::vision_dense`] tower:
    /// (B, projection_dim) and (B L, projection_dim).
    pub fn embed_crops_dense(&self, ctx: &GpuContext, crops: &Graph, tower: &Tower) -> Result<(Vec<f32>, Vec<f32>)> {
        let cls = self.embed_crops(ctx, crops, tower)?;
        Ok((cls, self.read_dense(ctx, tower)?))
    }

    /// The dense embeddings (B L, projection_dim) of the tower's last run.
    pub fn read_dense(&self, ctx: &GpuContext, tower: &Tower) -> Result<Vec<f32>> {
        let dense =
            tower.dense.as_ref().ok_or_else(|| Error::invalid("clip", "the tower was built without its dense head"))?;
        download(ctx, dense, tower.batch * tower.seq * self.weights.config.projection_dim)
    }

    /// Reads the vision tower's input back (tests of the crop kernel).
    pub fn read_input(&self, ctx: &GpuContext, tower: &Tower) -> Result<Vec<f32>> {
        let v = &self.weights.config.vision_config;
        download(ctx, &tower.input, tower.batch * v.num_channels * v.image_size * v.image_size)
    }

    fn run(&self, ctx: &GpuContext, tower: &Tower) -> Result<Vec<f32>> {
        ctx.scoped("CLIP tower", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            tower.graph.record(&self.kernels, &mut enc, 0..tower.graph.ops.len());
            ctx.queue.submit([enc.finish()]);
        })?;
        download(ctx, &tower.out, tower.batch * self.weights.config.projection_dim)
    }

    /// Image embeddings (B, projection_dim) of CLIP-normalised pixels (B, C, S, S).
    pub fn embed_images(&self, ctx: &GpuContext, tower: &Tower, pixels: &[f32]) -> Result<Vec<f32>> {
        let v = &self.weights.config.vision_config;
        let n = tower.batch * v.num_channels * v.image_size * v.image_size;
        if pixels.len() != n {
            return Err(Error::invalid("images", format!("{} pixel values for a batch needing {n}", pixels.len())));
        }
        ctx.queue.write_buffer(&tower.input, 0, bytemuck::cast_slice(pixels));
        self.run(ctx, tower)
    }

    /// Text embeddings (B, projection_dim) of token ids (B, seq); pooled at the end token, the
    /// position of the largest id as the reference does.
    pub fn embed_texts(&self, ctx: &GpuContext, tower: &Tower, ids: &[u32]) -> Result<Vec<f32>> {
        if ids.len() != tower.batch * tower.seq {
            return Err(Error::invalid(
                "text",
                format!("{} token ids for a batch needing {}", ids.len(), tower.batch * tower.seq),
            ));
        }
        let vocab = self.weights.config.text_config.vocab_size as u32;
        if let Some(bad) = ids.iter().find(|&&i| i >= vocab) {
            return Err(Error::invalid("text", format!("token id {bad} is outside the vocabulary of {vocab}")));
        }
        let f: Vec<f32> = ids.iter().map(|&i| i as f32).collect();
        ctx.queue.write_buffer(&tower.input, 0, bytemuck::cast_slice(&f));
        let idx: Vec<f32> = ids
            .chunks(tower.seq)
            .enumerate()
            .map(|(b, row)| (b * tower.seq + crate::model::clip::pooled_position(row)) as f32)
            .collect();
        ctx.queue.write_buffer(&tower.pool_idx, 0, bytemuck::cast_slice(&idx));
        self.run(ctx, tower)
    }
}
