//! The ConditionalTemporalUnet in candle: one struct per PyTorch module, each built from a
//! `VarBuilder` at its module path, so the checkpoint's tensor names and shapes are made in
//! one place, as the tree is built. Built from loaded [`Weights`] it is the reference the WGSL
//! network is tested against and the CPU baseline of `bench unet`; built on a `VarMap`
//! ([`CandleUnet::trainable`]) every parameter is a `Var` that an optimiser can step.
//! [`UnetConfig::tensors`] and the GPU network read the names from the same tree
//! ([`CandleUnet::skeleton`]).

use std::collections::HashMap;
use std::sync::Mutex;

use candle_core::{DType, Device, Shape, Tensor, Var, D};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{VarBuilder, VarMap};

use super::fused;
use super::pose::{self, PoseMaps};
use super::{TensorSpec, UnetConfig, Weights};
use crate::error::{Error, Result};

fn ce(e: candle_core::Error) -> Error {
    Error::invalid("candle network", e.to_string())
}

type R<T> = std::result::Result<T, candle_core::Error>;

pub use super::fused::mish;

/// y = x W^T (+ b) over the last dimension of x.
pub struct Linear {
    pub path: String,
    pub weight: Tensor,
    pub bias: Option<Tensor>,
}

impl Linear {
    fn new(vb: VarBuilder, inputs: usize, outputs: usize, bias: bool) -> R<Self> {
        let weight = vb.get((outputs, inputs), "weight")?;
        let bias = if bias { Some(vb.get(outputs, "bias")?) } else { None };
        Ok(Linear { path: vb.prefix(), weight, bias })
    }

    pub fn forward(&self, x: &Tensor) -> R<Tensor> {
        let y = x.broadcast_matmul(&self.weight.t()?)?;
        match &self.bias {
            Some(b) => y.broadcast_add(b),
            None => Ok(y),
        }
    }
}

/// Conv1d on (B, C, T).
pub struct Conv1d {
    pub path: String,
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    pub pad: usize,
    pub stride: usize,
}

impl Conv1d {
    fn new(vb: VarBuilder, cin: usize, cout: usize, k: usize, pad: usize, stride: usize, bias: bool) -> R<Self> {
        let weight = vb.get((cout, cin, k), "weight")?;
        let bias = if bias { Some(vb.get(cout, "bias")?) } else { None };
        Ok(Conv1d { path: vb.prefix(), weight, bias, pad, stride })
    }

    pub fn forward(&self, x: &Tensor) -> R<Tensor> {
        conv1d_bias(x, &self.weight, self.bias.as_ref(), self.pad, self.stride)
    }
}

/// Upsample1d: ConvTranspose1d(C, C, 4, stride 2, pad 1), computed by output parity as two
/// 2-tap convolutions (even outputs 2u read x[u - 1], x[u] with taps 3, 1; odd outputs 2u + 1
/// read x[u], x[u + 1] with taps 2, 0), because candle has no gradient for conv_transpose1d.
pub struct Upsample {
    pub path: String,
    pub weight: Tensor,
    pub bias: Tensor,
}

impl Upsample {
    fn new(vb: VarBuilder, c: usize) -> R<Self> {
        Ok(Upsample { path: vb.prefix(), weight: vb.get((c, c, 4), "weight")?, bias: vb.get(c, "bias")? })
    }

    pub fn forward(&self, x: &Tensor) -> R<Tensor> {
        let (b, c, t) = x.dims3()?;
        // the (Cout, Cin, 2) kernel of taps `a`, `b` of the (Cin, Cout, 4) weight
        let phase = |a: usize, b: usize| -> R<Tensor> {
            Tensor::cat(&[&self.weight.narrow(2, a, 1)?, &self.weight.narrow(2, b, 1)?], 2)?
                .transpose(0, 1)?
                .contiguous()
        };
        let even = conv1d(x, &phase(3, 1)?, 1, 1)?.narrow(2, 0, t)?;
        let odd = conv1d(x, &phase(2, 0)?, 1, 1)?.narrow(2, 1, t)?;
        Tensor::stack(&[&even, &odd], 3)?.reshape((b, c, 2 * t))?.broadcast_add(&self.bias.reshape(((), 1))?)
    }
}

/// GroupNorm over (C / groups channels x T), eps 1e-5, with its affine.
pub struct GroupNorm {
    pub path: String,
    pub weight: Tensor,
    pub bias: Tensor,
    pub groups: usize,
}

impl GroupNorm {
    fn new(vb: VarBuilder, c: usize, groups: usize) -> R<Self> {
        Ok(GroupNorm { path: vb.prefix(), weight: vb.get(c, "weight")?, bias: vb.get(c, "bias")?, groups })
    }

    pub fn forward(&self, x: &Tensor) -> R<Tensor> {
        fused::group_norm(x, &self.weight, &self.bias, self.groups, false)
    }

    /// Mish(GroupNorm(x)) as one op.
    pub fn forward_mish(&self, x: &Tensor) -> R<Tensor> {
        fused::group_norm(x, &self.weight, &self.bias, self.groups, true)
    }
}

/// Conv1dBlock: `block.0` conv (pad k/2) -> `block.2` GroupNorm -> Mish.
pub struct ConvBlock {
    pub path: String,
    pub conv: Conv1d,
    pub norm: GroupNorm,
}

impl ConvBlock {
    fn new(vb: VarBuilder, cin: usize, cout: usize, k: usize, groups: usize) -> R<Self> {
        Ok(ConvBlock {
            path: vb.prefix(),
            conv: Conv1d::new(vb.pp("block.0"), cin, cout, k, k / 2, 1, true)?,
            norm: GroupNorm::new(vb.pp("block.2"), cout, groups)?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> R<Tensor> {
        self.norm.forward_mish(&self.conv.forward(x)?)
    }
}

/// ResidualTemporalBlock: block1, + time_mlp(emb), FiLM by film.net.1(Mish(emb)), block2,
/// + residual(x) (a 1x1 Conv1d where the width changes).
pub struct Rtb {
    pub path: String,
    pub block1: ConvBlock,
    pub block2: ConvBlock,
    pub time_mlp: Linear,
    pub film: Linear,
    pub residual: Option<Conv1d>,
}

impl Rtb {
    fn new(vb: VarBuilder, cin: usize, cout: usize, cfg: &UnetConfig) -> R<Self> {
        let td = cfg.time_dim;
        Ok(Rtb {
            path: vb.prefix(),
            block1: ConvBlock::new(vb.pp("block1"), cin, cout, 5, cfg.groups)?,
            block2: ConvBlock::new(vb.pp("block2"), cout, cout, 5, cfg.groups)?,
            time_mlp: Linear::new(vb.pp("time_mlp"), td, cout, true)?,
            film: Linear::new(vb.pp("film.net.1"), td, 2 * cout, true)?,
            residual: if cin != cout { Some(Conv1d::new(vb.pp("residual"), cin, cout, 1, 0, 1, true)?) } else { None },
        })
    }

    /// With the context `emb` (B, time_dim).
    pub fn forward(&self, x: &Tensor, emb: &Tensor) -> R<Tensor> {
        let mut h = self.block1.forward(x)?;
        let film = self.film.forward(&mish(emb)?)?;
        h = fused::film(&h, &self.time_mlp.forward(emb)?, &film)?;
        h = self.block2.forward(&h)?;
        match &self.residual {
            Some(r) => h + r.forward(x)?,
            None => h + x,
        }
    }
}

/// LayerNorm over channels for every time step (biased variance, eps 1e-5), `g`, `b` of
/// shape (1, C, 1).
pub struct ChannelNorm {
    pub path: String,
    pub g: Tensor,
    pub b: Tensor,
}

impl ChannelNorm {
    fn new(vb: VarBuilder, c: usize) -> R<Self> {
        Ok(ChannelNorm { path: vb.prefix(), g: vb.get((1, c, 1), "g")?, b: vb.get((1, c, 1), "b")? })
    }

    pub fn forward(&self, x: &Tensor) -> R<Tensor> {
        let mean = x.mean_keepdim(1)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(1)?;
        let xn = xc.broadcast_div(&(var + 1e-5)?.sqrt()?)?;
        xn.broadcast_mul(&self.g)?.broadcast_add(&self.b)
    }
}

/// LinearAttention on (B, C, T): to_qkv (no bias), softmax of k over time, to_out.
pub struct LinearAttention {
    pub path: String,
    pub to_qkv: Conv1d,
    pub to_out: Conv1d,
    pub heads: usize,
    pub dim_head: usize,
}

impl LinearAttention {
    fn new(vb: VarBuilder, c: usize, heads: usize, dim_head: usize) -> R<Self> {
        let hidden = heads * dim_head;
        Ok(LinearAttention {
            path: vb.prefix(),
            to_qkv: Conv1d::new(vb.pp("to_qkv"), c, 3 * hidden, 1, 0, 1, false)?,
            to_out: Conv1d::new(vb.pp("to_out"), hidden, c, 1, 0, 1, true)?,
            heads,
            dim_head,
        })
    }

    pub fn forward(&self, x: &Tensor) -> R<Tensor> {
        let (b, _, t) = x.dims3()?;
        let (heads, dh) = (self.heads, self.dim_head);
        let qkv = self.to_qkv.forward(x)?.reshape((b, 3, heads, dh, t))?;
        let q = (qkv.narrow(1, 0, 1)?.squeeze(1)? * (dh as f64).powf(-0.5))?;
        let k = candle_nn::ops::softmax(&qkv.narrow(1, 1, 1)?.squeeze(1)?, D::Minus1)?;
        let v = qkv.narrow(1, 2, 1)?.squeeze(1)?;
        // context[d, e] = sum_n k[d, n] v[e, n]; out[e, n] = sum_d context[d, e] q[d, n]
        let context = k.contiguous()?.matmul(&v.t()?.contiguous()?)?;
        let out = context.t()?.contiguous()?.matmul(&q.contiguous()?)?.reshape((b, heads * dh, t))?;
        self.to_out.forward(&out)
    }
}

/// Residual(PreNorm(LinearAttention)): `fn.norm`, `fn.fn`.
pub struct AttnBlock {
    pub path: String,
    pub norm: ChannelNorm,
    pub attn: LinearAttention,
}

impl AttnBlock {
    fn new(vb: VarBuilder, c: usize, cfg: &UnetConfig) -> R<Self> {
        Ok(AttnBlock {
            path: vb.prefix(),
            norm: ChannelNorm::new(vb.pp("fn.norm"), c)?,
            attn: LinearAttention::new(vb.pp("fn.fn"), c, cfg.attn_heads, cfg.attn_dim_head)?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> R<Tensor> {
        x + self.attn.forward(&self.norm.forward(x)?)?
    }
}

/// Conv2d 3x3, stride 2, pad 1, then Mish: a step of the belief encoders.
pub struct Conv2dMish {
    pub path: String,
    pub weight: Tensor,
    pub bias: Tensor,
}

impl Conv2dMish {
    fn new(vb: VarBuilder, cin: usize, cout: usize) -> R<Self> {
        Ok(Conv2dMish { path: vb.prefix(), weight: vb.get((cout, cin, 3, 3), "weight")?, bias: vb.get(cout, "bias")? })
    }

    pub fn forward(&self, x: &Tensor) -> R<Tensor> {
        fused::bias_mish(&conv2d_3x3_s2(x, &self.weight)?, &self.bias)
    }
}

/// `belief_encoder.net`: three Conv2dMish [0, 2, 4], global average pool, Linear [8].
pub struct BeliefEncoder {
    pub convs: Vec<Conv2dMish>,
    pub out: Linear,
}

impl BeliefEncoder {
    fn new(vb: VarBuilder, cfg: &UnetConfig) -> R<Self> {
        let mut cin = cfg.belief_planes();
        let mut convs = Vec::new();
        for (i, &c) in cfg.belief_channels.iter().enumerate() {
            convs.push(Conv2dMish::new(vb.pp(2 * i), cin, c)?);
            cin = c;
        }
        Ok(BeliefEncoder { convs, out: Linear::new(vb.pp(8), cin, cfg.belief_dim, true)? })
    }

    /// (B, planes, H, W) -> (B, belief_dim).
    pub fn forward(&self, belief: &Tensor) -> R<Tensor> {
        let mut h = belief.clone();
        for c in &self.convs {
            h = c.forward(&h)?;
        }
        self.out.forward(&h.mean(D::Minus1)?.mean(D::Minus1)?)
    }
}

/// `belief_token_encoder.conv`: three Conv2dMish [0, 2, 4], then an adaptive average pool to
/// a grid of tokens.
pub struct TokenEncoder {
    pub convs: Vec<Conv2dMish>,
    pub grid: usize,
}

impl TokenEncoder {
    fn new(vb: VarBuilder, cfg: &UnetConfig) -> R<Self> {
        let mut cin = cfg.belief_planes();
        let mut convs = Vec::new();
        let chans = cfg.token_channels.iter().copied().chain(std::iter::once(cfg.mid_dim()));
        for (i, c) in chans.enumerate() {
            convs.push(Conv2dMish::new(vb.pp(2 * i), cin, c)?);
            cin = c;
        }
        Ok(TokenEncoder { convs, grid: cfg.token_grid })
    }

    /// (B, planes, H, W) -> (B, grid^2, mid) tokens, row-major over the grid.
    pub fn forward(&self, belief: &Tensor) -> R<Tensor> {
        let mut h = belief.clone();
        for c in &self.convs {
            h = c.forward(&h)?;
        }
        let pooled = adaptive_avg_pool2d(&h, self.grid)?;
        let (b, c, g, _) = pooled.dims4()?;
        pooled.reshape((b, c, g * g))?.transpose(1, 2)?.contiguous()
    }
}

/// `mid_cross_attn`: softmax(q k^T / sqrt(dh)) v of the sample over the belief tokens.
pub struct CrossAttention {
    pub path: String,
    pub to_q: Linear,
    pub to_kv: Linear,
    pub to_out: Linear,
    pub heads: usize,
    pub dim_head: usize,
}

impl CrossAttention {
    fn new(vb: VarBuilder, cfg: &UnetConfig) -> R<Self> {
        let (mid, inner) = (cfg.mid_dim(), cfg.cross_heads * cfg.cross_dim_head);
        Ok(CrossAttention {
            path: vb.prefix(),
            to_q: Linear::new(vb.pp("to_q"), mid, inner, false)?,
            to_kv: Linear::new(vb.pp("to_kv"), mid, 2 * inner, false)?,
            to_out: Linear::new(vb.pp("to_out"), inner, mid, true)?,
            heads: cfg.cross_heads,
            dim_head: cfg.cross_dim_head,
        })
    }

    /// x (B, C, T) over tokens (B, N, C); returns the attended (B, C, T), without x.
    pub fn forward(&self, x: &Tensor, tokens: &Tensor) -> R<Tensor> {
        let (b, _, t) = x.dims3()?;
        let (heads, dh) = (self.heads, self.dim_head);
        let inner = heads * dh;
        let q = self.to_q.forward(&x.transpose(1, 2)?.contiguous()?)?;
        let kv = self.to_kv.forward(tokens)?;
        let n = kv.dims()[1];
        let split =
            |z: &Tensor, len: usize| -> R<Tensor> { z.reshape((b, len, heads, dh))?.transpose(1, 2)?.contiguous() };
        let qh = split(&q, t)?;
        let kh = split(&kv.narrow(2, 0, inner)?, n)?;
        let vh = split(&kv.narrow(2, inner, inner)?, n)?;
        let att = candle_nn::ops::softmax(&(qh.matmul(&kh.t()?)? * (dh as f64).powf(-0.5))?, D::Minus1)?;
        let o = att.matmul(&vh)?.transpose(1, 2)?.reshape((b, t, inner))?;
        self.to_out.forward(&o)?.transpose(1, 2)?.contiguous()
    }
}

/// `downs.{l}`: [0] and [1] RTBs, [2] the attention block (its output is the level's skip),
/// [3] `conv`, the stride-2 Downsample1d, on every level but the last.
pub struct Down {
    pub rtb0: Rtb,
    pub rtb1: Rtb,
    pub attn: AttnBlock,
    pub down: Option<Conv1d>,
}

/// `ups.{u}`: [0] the RTB on concat(x, skip), [1] RTB, [2] attention block, [3] `conv`, the
/// Upsample1d.
pub struct Up {
    pub rtb0: Rtb,
    pub rtb1: Rtb,
    pub attn: AttnBlock,
    pub up: Upsample,
}

/// The whole network.
pub struct CandleUnet {
    pub config: UnetConfig,
    /// `time_mlp.1`, `time_mlp.3` (Mish between).
    pub time_mlp: (Linear, Linear),
    pub belief_encoder: BeliefEncoder,
    pub belief_token_encoder: TokenEncoder,
    pub context_proj: Linear,
    pub downs: Vec<Down>,
    pub mid1: Rtb,
    pub mid_cross_attn: CrossAttention,
    pub mid_attn: AttnBlock,
    pub mid2: Rtb,
    pub ups: Vec<Up>,
    /// `final.0` Conv1dBlock(dim, dim, 5), `final.1` Conv1d(dim, transition_dim, 1).
    pub final_block: ConvBlock,
    pub final_conv: Conv1d,
    dev: Device,
}

/// A VarBuilder backend that records every tensor asked for and hands back zeros that take
/// no memory (a broadcast scalar): the skeleton of the tree, its names and shapes.
struct Recorder(std::sync::Arc<Mutex<Vec<TensorSpec>>>);

impl SimpleBackend for Recorder {
    fn get(&self, s: Shape, name: &str, _: candle_nn::Init, dtype: DType, dev: &Device) -> R<Tensor> {
        let spec = TensorSpec { name: name.to_string(), shape: s.dims().to_vec() };
        self.0.lock().map_err(|_| candle_core::Error::Msg("recorder lock".into()))?.push(spec);
        Tensor::zeros((), dtype, dev)?.broadcast_as(s)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> R<Tensor> {
        Err(candle_core::Error::CannotFindTensor { path: name.to_string() })
    }

    fn contains_tensor(&self, _: &str) -> bool {
        false
    }
}

impl CandleUnet {
    /// The network on `vb`: each module takes its parameters at its module path.
    pub fn from_vb(vb: VarBuilder, cfg: &UnetConfig) -> R<Self> {
        // in module order, as the checkpoint lists its tensors (seeded random weights draw
        // them in this order)
        let td = cfg.time_dim;
        let time_mlp =
            (Linear::new(vb.pp("time_mlp.1"), td, 4 * td, true)?, Linear::new(vb.pp("time_mlp.3"), 4 * td, td, true)?);
        let belief_encoder = BeliefEncoder::new(vb.pp("belief_encoder.net"), cfg)?;
        let belief_token_encoder = TokenEncoder::new(vb.pp("belief_token_encoder.conv"), cfg)?;
        let context_proj = Linear::new(vb.pp("context_proj"), td + cfg.belief_dim, td, true)?;
        let dims = cfg.dims();
        let levels = dims.len() - 1;
        let mut downs = Vec::new();
        for l in 0..levels {
            // the first block also reads the pose features, where the config has them
            let (i, o) = (if l == 0 { cfg.input_dim() } else { dims[l] }, dims[l + 1]);
            let p = vb.pp("downs").pp(l);
            downs.push(Down {
                rtb0: Rtb::new(p.pp(0), i, o, cfg)?,
                rtb1: Rtb::new(p.pp(1), o, o, cfg)?,
                attn: AttnBlock::new(p.pp(2), o, cfg)?,
                down: if l + 1 < levels { Some(Conv1d::new(p.pp("3.conv"), o, o, 3, 1, 2, true)?) } else { None },
            });
        }
        let mid = cfg.mid_dim();
        let mid1 = Rtb::new(vb.pp("mid1"), mid, mid, cfg)?;
        let mid_cross_attn = CrossAttention::new(vb.pp("mid_cross_attn"), cfg)?;
        let mid_attn = AttnBlock::new(vb.pp("mid_attn"), mid, cfg)?;
        let mid2 = Rtb::new(vb.pp("mid2"), mid, mid, cfg)?;
        let mut ups = Vec::new();
        for (u, l) in (1..levels).rev().enumerate() {
            let (i, o) = (dims[l], dims[l + 1]);
            let p = vb.pp("ups").pp(u);
            ups.push(Up {
                rtb0: Rtb::new(p.pp(0), 2 * o, i, cfg)?,
                rtb1: Rtb::new(p.pp(1), i, i, cfg)?,
                attn: AttnBlock::new(p.pp(2), i, cfg)?,
                up: Upsample::new(p.pp("3.conv"), i)?,
            });
        }
        let final_block = ConvBlock::new(vb.pp("final.0"), cfg.dim, cfg.dim, 5, cfg.groups)?;
        let final_conv = Conv1d::new(vb.pp("final.1"), cfg.dim, cfg.transition_dim, 1, 0, 1, true)?;
        Ok(CandleUnet {
            config: cfg.clone(),
            time_mlp,
            belief_encoder,
            belief_token_encoder,
            context_proj,
            downs,
            mid1,
            mid_cross_attn,
            mid_attn,
            mid2,
            ups,
            final_block,
            final_conv,
            dev: vb.device().clone(),
        })
    }

    /// The reference network on the CPU, with the tensors of `w`.
    pub fn new(w: &Weights) -> Result<Self> {
        let dev = Device::Cpu;
        let mut map = HashMap::new();
        for (n, t) in &w.tensors {
            map.insert(n.clone(), Tensor::from_vec(t.data.clone(), t.shape.as_slice(), &dev).map_err(ce)?);
        }
        Self::from_vb(VarBuilder::from_tensors(map, DType::F32, &dev), &w.config).map_err(ce)
    }

    /// The network with every parameter a `Var` (of `dtype` on `dev`) of the returned map,
    /// initialised from `w`: the one to train (an optimiser steps `varmap.all_vars()`;
    /// `varmap.save` writes them).
    pub fn trainable(w: &Weights, dtype: DType, dev: &Device) -> Result<(Self, VarMap)> {
        let varmap = VarMap::new();
        {
            let mut vars = varmap.data().lock().map_err(|_| Error::invalid("candle network", "var map lock"))?;
            for (n, t) in &w.tensors {
                let v = Tensor::from_vec(t.data.clone(), t.shape.as_slice(), dev).and_then(|t| t.to_dtype(dtype));
                vars.insert(n.clone(), Var::from_tensor(&v.map_err(ce)?).map_err(ce)?);
            }
        }
        let net = Self::from_vb(VarBuilder::from_varmap(&varmap, dtype, dev), &w.config).map_err(ce)?;
        Ok((net, varmap))
    }

    /// The tree of `cfg` with no parameters behind it, and every tensor it reads, in module
    /// order: the names and shapes the GPU network and the weight loader use.
    pub fn skeleton(cfg: &UnetConfig) -> Result<(Self, Vec<TensorSpec>)> {
        let specs = std::sync::Arc::new(Mutex::new(Vec::new()));
        let vb = VarBuilder::from_backend(Box::new(Recorder(specs.clone())), DType::F32, Device::Cpu);
        let net = Self::from_vb(vb, cfg).map_err(ce)?;
        let specs = specs.lock().map_err(|_| Error::invalid("candle network", "recorder lock"))?.clone();
        Ok((net, specs))
    }

    pub fn device(&self) -> &Device {
        &self.dev
    }

    /// The context `emb` (B, time_dim) for the steps `ks` (one per row) and belief embedding
    /// (B, belief_dim).
    pub fn context(&self, ks: &[f32], belief_emb: &Tensor) -> R<Tensor> {
        let td = self.config.time_dim;
        let te: Vec<f32> = ks.iter().flat_map(|&k| sinusoidal(k, td)).collect();
        let te = Tensor::from_vec(te, (ks.len(), td), &self.dev)?.to_dtype(belief_emb.dtype())?;
        let temb = self.time_mlp.1.forward(&mish(&self.time_mlp.0.forward(&te)?)?)?;
        self.context_proj.forward(&Tensor::cat(&[&temb, belief_emb], 1)?)
    }

    /// Predicted noise (B, T, 4) for samples x (B, T, 4) at step k, given the belief
    /// embedding (B, belief_dim), tokens (B, N, mid) from the encoders, and the pose features
    /// (B, T, pose::COUNT) where the config has them.
    pub fn forward_encoded(
        &self,
        x: &Tensor,
        k: f32,
        belief_emb: &Tensor,
        tokens: &Tensor,
        feats: Option<&Tensor>,
    ) -> R<Tensor> {
        self.forward_steps(x, &vec![k; x.dims()[0]], belief_emb, tokens, feats)
    }

    /// [`Self::forward_encoded`] with each sample at its own step `ks[b]` (training).
    pub fn forward_steps(
        &self,
        x: &Tensor,
        ks: &[f32],
        belief_emb: &Tensor,
        tokens: &Tensor,
        feats: Option<&Tensor>,
    ) -> R<Tensor> {
        let emb = self.context(ks, belief_emb)?;
        let input = match (self.config.pose_grid > 0, feats) {
            (false, _) => x.clone(),
            (true, Some(f)) => Tensor::cat(&[x, &f.to_dtype(x.dtype())?], 2)?,
            (true, None) => candle_core::bail!("the network reads pose features and none were given"),
        };
        let mut h = input.transpose(1, 2)?.contiguous()?;
        let mut skips = Vec::new();
        for d in &self.downs {
            h = d.rtb0.forward(&h, &emb)?;
            h = d.rtb1.forward(&h, &emb)?;
            h = d.attn.forward(&h)?;
            skips.push(h.clone());
            if let Some(down) = &d.down {
                h = down.forward(&h)?;
            }
        }
        h = self.mid1.forward(&h, &emb)?;
        h = (&h + self.mid_cross_attn.forward(&h, tokens)?)?;
        h = self.mid_attn.forward(&h)?;
        h = self.mid2.forward(&h, &emb)?;
        for u in &self.ups {
            let skip = skips.pop().expect("one skip per level");
            h = Tensor::cat(&[&h, &skip], 1)?;
            h = u.rtb0.forward(&h, &emb)?;
            h = u.rtb1.forward(&h, &emb)?;
            h = u.attn.forward(&h)?;
            h = u.up.forward(&h)?;
        }
        h = self.final_conv.forward(&self.final_block.forward(&h)?)?;
        h.transpose(1, 2)?.contiguous()
    }

    /// The pose features (B, T, COUNT) of samples x (B T 4 values, time-major), sample b read
    /// from `maps[b]`, or all from `maps[0]` when one map is given; None without `pose_grid`.
    pub fn pose_features(&self, x: &[f32], b: usize, t: usize, maps: &[&PoseMaps]) -> R<Option<Tensor>> {
        if self.config.pose_grid == 0 {
            return Ok(None);
        }
        let c = self.config.transition_dim;
        if !(maps.len() == 1 || maps.len() == b) || x.len() != b * t * c {
            candle_core::bail!(
                "pose features need one map or {b}, and ({b}, {t}, {c}) values; {} maps given",
                maps.len()
            );
        }
        let map = |i: usize| if maps.len() == 1 { maps[0] } else { maps[i] };
        let f: Vec<f32> = x.chunks(t * c).enumerate().flat_map(|(i, s)| map(i).sample(s, c)).collect();
        Ok(Some(Tensor::from_vec(f, (b, t, pose::COUNT), &self.dev)?))
    }

    /// One network evaluation: x (B, T, 4) flat, belief (H, W) shared by the batch.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        x: &[f32],
        b: usize,
        t: usize,
        k: f32,
        belief: &[f32],
        h: usize,
        w: usize,
    ) -> Result<Vec<f32>> {
        let enc = self.encode(belief, h, w)?;
        self.step(x, b, t, k, &enc)
    }

    /// The encoders (and the pose-feature planes) of a belief: the per-plan part.
    pub fn encode(&self, belief: &[f32], h: usize, w: usize) -> Result<Encoded> {
        let run = || -> R<Encoded> {
            let (nb, nh, nw) = self.config.network_belief(belief, h, w);
            let bt = Tensor::from_vec(nb, (1, self.config.belief_planes(), nh, nw), &self.dev)?;
            Ok(Encoded {
                emb: self.belief_encoder.forward(&bt)?,
                tokens: self.belief_token_encoder.forward(&bt)?,
                pose: self.config.pose_maps(belief, h, w),
            })
        };
        run().map_err(ce)
    }

    /// One step with precomputed encodings (broadcast over the batch).
    pub fn step(&self, x: &[f32], b: usize, t: usize, k: f32, enc: &Encoded) -> Result<Vec<f32>> {
        let run = || -> R<Vec<f32>> {
            let xt = Tensor::from_vec(x.to_vec(), (b, t, self.config.transition_dim), &self.dev)?;
            let emb = enc.emb.repeat((b, 1))?;
            let tokens = enc.tokens.repeat((b, 1, 1))?;
            let maps: Vec<&PoseMaps> = enc.pose.iter().collect();
            let feats = self.pose_features(x, b, t, &maps)?;
            self.forward_encoded(&xt, k, &emb, &tokens, feats.as_ref())?.flatten_all()?.to_dtype(DType::F32)?.to_vec1()
        };
        run().map_err(ce)
    }
}

/// What the per-plan part of the network computes from a belief: the belief embedding
/// (1, belief_dim), the tokens (1, N, mid) and the pose-feature planes (with `pose_grid`).
pub struct Encoded {
    pub emb: Tensor,
    pub tokens: Tensor,
    pub pose: Option<PoseMaps>,
}

/// Conv1d of x (B, Cin, T) with w (Cout, Cin, K), zero padding `pad` and `stride`. Where a
/// gradient may be taken (x or w is, or comes from, a `Var`) it runs as im2col (K shifted,
/// strided views of the padded input) and one matmul, because candle 0.9.2's own `conv1d`
/// computes the kernel's gradient wrongly for batches of more than one (the test of the
/// network's gradients against finite differences caught it); elsewhere (the reference)
/// candle's faster `conv1d`, which computes the same values.
pub fn conv1d(x: &Tensor, w: &Tensor, pad: usize, stride: usize) -> R<Tensor> {
    conv1d_bias(x, w, None, pad, stride)
}

/// [`conv1d`] plus a bias (Cout) where given; with a gradient, one fused op
/// ([`super::im2col::conv`]).
pub fn conv1d_bias(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, pad: usize, stride: usize) -> R<Tensor> {
    if !(x.track_op() || w.track_op() || bias.is_some_and(|b| b.track_op())) {
        let y = x.conv1d(w, pad, stride, 1, 1)?;
        return match bias {
            Some(b) => y.broadcast_add(&b.reshape(((), 1))?),
            None => Ok(y),
        };
    }
    super::im2col::conv(x, w, bias, super::im2col::Window::one_d(w.dims()[2], stride, pad))
}

/// [`conv1d`] as im2col and one matmul, whose gradient candle computes right.
pub fn conv1d_im2col(x: &Tensor, w: &Tensor, pad: usize, stride: usize) -> R<Tensor> {
    super::im2col::conv1d(x, w, pad, stride)
}

/// Conv2d 3x3, stride 2, padding 1, as im2col and one matmul. candle 0.9.2's own `conv2d`
/// gives wrong results for some shapes on the CPU (e.g. Cin 8 on an 8 x 8 input with stride
/// 2), so the network does not use it.
pub fn conv2d_3x3_s2(x: &Tensor, w: &Tensor) -> R<Tensor> {
    super::im2col::conv(x, w, None, super::im2col::Window::square(3, 2, 1))
}

/// PyTorch's AdaptiveAvgPool2d to (g, g): bins [floor(i In / g), ceil((i + 1) In / g)).
/// Where g divides the input (the network's case) it is a reshape and a mean, which the
/// gradient passes through; otherwise the bins are summed on the host (reference only).
pub fn adaptive_avg_pool2d(x: &Tensor, g: usize) -> R<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    if h == g && w == g {
        return Ok(x.clone());
    }
    if h % g == 0 && w % g == 0 {
        return x.reshape((b, c, g, h / g, g, w / g))?.mean(5)?.mean(3);
    }
    let data: Vec<f32> = x.flatten_all()?.to_vec1()?;
    let mut out = vec![0f32; b * c * g * g];
    for bc in 0..b * c {
        for i in 0..g {
            let (r0, r1) = (i * h / g, ((i + 1) * h).div_ceil(g));
            for j in 0..g {
                let (c0, c1) = (j * w / g, ((j + 1) * w).div_ceil(g));
                let mut s = 0f64;
                for r in r0..r1 {
                    for cc in c0..c1 {
                        s += data[bc * h * w + r * w + cc] as f64;
                    }
                }
                out[bc * g * g + i * g + j] = (s / ((r1 - r0) * (c1 - c0)) as f64) as f32;
            }
        }
    }
    Tensor::from_vec(out, (b, c, g, g), x.device())
}

/// The sinusoidal step embedding: [sin(k f_n), cos(k f_n)], f_n = exp(-ln(10000) n / (half - 1)).
pub fn sinusoidal(k: f32, dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let f: Vec<f32> = (0..half).map(|n| (-(10000f32.ln()) * n as f32 / (half as f32 - 1.0)).exp()).collect();
    f.iter().map(|&f| (k * f).sin()).chain(f.iter().map(|&f| (k * f).cos())).collect()
}
