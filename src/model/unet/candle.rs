//! The whole ConditionalTemporalUnet in candle on the CPU, from the same [`Weights`]: the
//! reference the WGSL network is tested against and the CPU baseline of `bench unet`.
//! Written from DESIGN.md's description with plain candle tensor ops, layer by layer.

use candle_core::{DType, Device, Tensor, D};

use crate::error::{Error, Result};
use crate::model::unet::{UnetConfig, Weights};

fn ce(e: candle_core::Error) -> Error {
    Error::invalid("candle reference", e.to_string())
}

type R<T> = std::result::Result<T, candle_core::Error>;

/// The network's tensors as candle tensors on the CPU.
pub struct CandleUnet {
    pub config: UnetConfig,
    tensors: std::collections::HashMap<String, Tensor>,
    dev: Device,
}

/// mish(x) = x tanh(softplus(x)), softplus computed without overflow.
pub fn mish(x: &Tensor) -> R<Tensor> {
    let sp = (x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?)?;
    x * sp.tanh()?
}

impl CandleUnet {
    pub fn new(w: &Weights) -> Result<Self> {
        let dev = Device::Cpu;
        let mut tensors = std::collections::HashMap::new();
        for (n, t) in &w.tensors {
            tensors.insert(n.clone(), Tensor::from_vec(t.data.clone(), t.shape.as_slice(), &dev).map_err(ce)?);
        }
        Ok(CandleUnet { config: w.config.clone(), tensors, dev })
    }

    fn t(&self, name: &str) -> &Tensor {
        self.tensors.get(name).unwrap_or_else(|| panic!("candle reference lacks {name}"))
    }

    /// y = x W^T + b over the last dimension of x.
    pub fn linear(&self, x: &Tensor, p: &str, bias: bool) -> R<Tensor> {
        let w = self.t(&format!("{p}.weight"));
        let y = x.broadcast_matmul(&w.t()?)?;
        if bias {
            y.broadcast_add(self.t(&format!("{p}.bias")))
        } else {
            Ok(y)
        }
    }

    pub fn conv1d(&self, x: &Tensor, p: &str, pad: usize, stride: usize, bias: bool) -> R<Tensor> {
        let y = x.conv1d(self.t(&format!("{p}.weight")), pad, stride, 1, 1)?;
        if bias {
            y.broadcast_add(&self.t(&format!("{p}.bias")).reshape(((), 1))?)
        } else {
            Ok(y)
        }
    }

    /// GroupNorm over (C/groups channels x T) with the affine of `p`.
    pub fn group_norm(&self, x: &Tensor, p: &str) -> R<Tensor> {
        let (b, c, t) = x.dims3()?;
        let g = self.config.groups;
        let xg = x.reshape((b, g, (c / g) * t))?;
        let mean = xg.mean_keepdim(D::Minus1)?;
        let xc = xg.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
        let xn = xc.broadcast_div(&(var + 1e-5)?.sqrt()?)?.reshape((b, c, t))?;
        let w = self.t(&format!("{p}.weight")).reshape(((), 1))?;
        let bb = self.t(&format!("{p}.bias")).reshape(((), 1))?;
        xn.broadcast_mul(&w)?.broadcast_add(&bb)
    }

    /// Conv1dBlock: conv (pad k/2) -> GroupNorm -> Mish.
    fn conv_block(&self, x: &Tensor, p: &str) -> R<Tensor> {
        let k = self.t(&format!("{p}.block.0.weight")).dims()[2];
        let h = self.conv1d(x, &format!("{p}.block.0"), k / 2, 1, true)?;
        mish(&self.group_norm(&h, &format!("{p}.block.2"))?)
    }

    /// ResidualTemporalBlock with time bias and FiLM from `emb` (B, time_dim).
    pub fn rtb(&self, x: &Tensor, emb: &Tensor, p: &str) -> R<Tensor> {
        let mut h = self.conv_block(x, &format!("{p}.block1"))?;
        let tb = self.linear(emb, &format!("{p}.time_mlp"), true)?.unsqueeze(2)?;
        h = h.broadcast_add(&tb)?;
        let film = self.linear(&mish(emb)?, &format!("{p}.film.net.1"), true)?;
        let c = h.dims()[1];
        let gamma = film.narrow(1, 0, c)?.unsqueeze(2)?;
        let beta = film.narrow(1, c, c)?.unsqueeze(2)?;
        h = h.broadcast_mul(&(gamma + 1.0)?)?.broadcast_add(&beta)?;
        h = self.conv_block(&h, &format!("{p}.block2"))?;
        let res = if self.tensors.contains_key(&format!("{p}.residual.weight")) {
            self.conv1d(x, &format!("{p}.residual"), 0, 1, true)?
        } else {
            x.clone()
        };
        h + res
    }

    /// LayerNorm over channels for every time step (biased variance, eps 1e-5).
    pub fn channel_norm(&self, x: &Tensor, p: &str) -> R<Tensor> {
        let mean = x.mean_keepdim(1)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(1)?;
        let xn = xc.broadcast_div(&(var + 1e-5)?.sqrt()?)?;
        xn.broadcast_mul(self.t(&format!("{p}.g")))?.broadcast_add(self.t(&format!("{p}.b")))
    }

    /// LinearAttention (no residual, no norm) on (B, C, T).
    pub fn linear_attention(&self, x: &Tensor, p: &str) -> R<Tensor> {
        let (b, _, t) = x.dims3()?;
        let (heads, dh) = (self.config.attn_heads, self.config.attn_dim_head);
        let qkv = self.conv1d(x, &format!("{p}.to_qkv"), 0, 1, false)?.reshape((b, 3, heads, dh, t))?;
        let q = (qkv.narrow(1, 0, 1)?.squeeze(1)? * (dh as f64).powf(-0.5))?;
        let k = candle_nn::ops::softmax(&qkv.narrow(1, 1, 1)?.squeeze(1)?, D::Minus1)?;
        let v = qkv.narrow(1, 2, 1)?.squeeze(1)?;
        // context[d, e] = sum_n k[d, n] v[e, n]; out[e, n] = sum_d context[d, e] q[d, n]
        let context = k.contiguous()?.matmul(&v.t()?.contiguous()?)?;
        let out = context.t()?.contiguous()?.matmul(&q.contiguous()?)?.reshape((b, heads * dh, t))?;
        self.conv1d(&out, &format!("{p}.to_out"), 0, 1, true)
    }

    /// Residual(PreNorm(LinearAttention)).
    pub fn attn_block(&self, x: &Tensor, p: &str) -> R<Tensor> {
        let n = self.channel_norm(x, &format!("{p}.fn.norm"))?;
        x + self.linear_attention(&n, &format!("{p}.fn.fn"))?
    }

    /// Stride-2 3x3 convolutions with Mish, as the belief encoders start.
    pub fn conv2d_mish(&self, x: &Tensor, p: &str) -> R<Tensor> {
        let y = conv2d_3x3_s2(x, self.t(&format!("{p}.weight")))?;
        mish(&y.broadcast_add(&self.t(&format!("{p}.bias")).reshape(((), 1, 1))?)?)
    }

    /// `belief_encoder`: (B, 1, H, W) -> (B, belief_dim).
    pub fn belief_embedding(&self, belief: &Tensor) -> R<Tensor> {
        let mut h = belief.clone();
        for i in 0..3 {
            h = self.conv2d_mish(&h, &format!("belief_encoder.net.{}", 2 * i))?;
        }
        let pooled = h.mean(D::Minus1)?.mean(D::Minus1)?;
        self.linear(&pooled, "belief_encoder.net.8", true)
    }

    /// `belief_token_encoder`: (B, 1, H, W) -> (B, grid^2, mid) tokens, row-major over the grid.
    pub fn belief_tokens(&self, belief: &Tensor) -> R<Tensor> {
        let mut h = belief.clone();
        for i in 0..3 {
            h = self.conv2d_mish(&h, &format!("belief_token_encoder.conv.{}", 2 * i))?;
        }
        let pooled = adaptive_avg_pool2d(&h, self.config.token_grid)?;
        let (b, c, g, _) = pooled.dims4()?;
        pooled.reshape((b, c, g * g))?.transpose(1, 2)?.contiguous()
    }

    /// Cross-attention of x (B, C, T) over tokens (B, N, C); returns the attended (B, C, T).
    pub fn cross_attention(&self, x: &Tensor, tokens: &Tensor) -> R<Tensor> {
        let (b, _, t) = x.dims3()?;
        let (heads, dh) = (self.config.cross_heads, self.config.cross_dim_head);
        let inner = heads * dh;
        let xt = x.transpose(1, 2)?.contiguous()?;
        let q = self.linear(&xt, "mid_cross_attn.to_q", false)?;
        let kv = self.linear(tokens, "mid_cross_attn.to_kv", false)?;
        let n = kv.dims()[1];
        let split =
            |z: &Tensor, len: usize| -> R<Tensor> { z.reshape((b, len, heads, dh))?.transpose(1, 2)?.contiguous() };
        let qh = split(&q, t)?;
        let kh = split(&kv.narrow(2, 0, inner)?, n)?;
        let vh = split(&kv.narrow(2, inner, inner)?, n)?;
        let att = (qh.matmul(&kh.t()?)? * (dh as f64).powf(-0.5))?;
        let att = candle_nn::ops::softmax(&att, D::Minus1)?;
        let o = att.matmul(&vh)?.transpose(1, 2)?.reshape((b, t, inner))?;
        self.linear(&o, "mid_cross_attn.to_out", true)?.transpose(1, 2)?.contiguous()
    }

    /// The context `emb` (B, time_dim) for step `k` and belief embedding (B, belief_dim).
    pub fn context(&self, k: f32, belief_emb: &Tensor) -> R<Tensor> {
        let b = belief_emb.dims()[0];
        let te = Tensor::from_vec(sinusoidal(k, self.config.time_dim), (1, self.config.time_dim), &self.dev)?;
        let te = te.repeat((b, 1))?;
        let h = mish(&self.linear(&te, "time_mlp.1", true)?)?;
        let temb = self.linear(&h, "time_mlp.3", true)?;
        self.linear(&Tensor::cat(&[&temb, belief_emb], 1)?, "context_proj", true)
    }

    /// Predicted noise (B, T, 4) for samples x (B, T, 4) at step k, given the belief
    /// embedding (B, belief_dim) and tokens (B, N, mid) from the encoders.
    pub fn forward_encoded(&self, x: &Tensor, k: f32, belief_emb: &Tensor, tokens: &Tensor) -> R<Tensor> {
        let emb = self.context(k, belief_emb)?;
        let mut h = x.transpose(1, 2)?.contiguous()?;
        let levels = self.config.dim_mults.len();
        let mut skips = Vec::new();
        for l in 0..levels {
            h = self.rtb(&h, &emb, &format!("downs.{l}.0"))?;
            h = self.rtb(&h, &emb, &format!("downs.{l}.1"))?;
            h = self.attn_block(&h, &format!("downs.{l}.2"))?;
            skips.push(h.clone());
            if l + 1 < levels {
                h = self.conv1d(&h, &format!("downs.{l}.3.conv"), 1, 2, true)?;
            }
        }
        h = self.rtb(&h, &emb, "mid1")?;
        h = (&h + self.cross_attention(&h, tokens)?)?;
        h = self.attn_block(&h, "mid_attn")?;
        h = self.rtb(&h, &emb, "mid2")?;
        for u in 0..levels - 1 {
            let skip = skips.pop().expect("one skip per level");
            h = Tensor::cat(&[&h, &skip], 1)?;
            h = self.rtb(&h, &emb, &format!("ups.{u}.0"))?;
            h = self.rtb(&h, &emb, &format!("ups.{u}.1"))?;
            h = self.attn_block(&h, &format!("ups.{u}.2"))?;
            let p = format!("ups.{u}.3.conv");
            h = h.conv_transpose1d(self.t(&format!("{p}.weight")), 1, 0, 2, 1, 1)?;
            h = h.broadcast_add(&self.t(&format!("{p}.bias")).reshape(((), 1))?)?;
        }
        h = self.conv_block(&h, "final.0")?;
        h = self.conv1d(&h, "final.1", 0, 1, true)?;
        h.transpose(1, 2)?.contiguous()
    }

    /// One network evaluation: x (B, T, 4) flat, belief (H, W) shared by the batch.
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
        let run = || -> R<Vec<f32>> {
            let xt = Tensor::from_vec(x.to_vec(), (b, t, self.config.transition_dim), &self.dev)?;
            let bt = Tensor::from_vec(belief.to_vec(), (1, 1, h, w), &self.dev)?;
            let emb = self.belief_embedding(&bt)?.repeat((b, 1))?;
            let tokens = self.belief_tokens(&bt)?.repeat((b, 1, 1))?;
            self.forward_encoded(&xt, k, &emb, &tokens)?.flatten_all()?.to_dtype(DType::F32)?.to_vec1()
        };
        run().map_err(ce)
    }

    /// The encoders alone, for benchmarking the per-plan part.
    pub fn encode(&self, belief: &[f32], h: usize, w: usize) -> Result<(Tensor, Tensor)> {
        let run = || -> R<(Tensor, Tensor)> {
            let bt = Tensor::from_vec(belief.to_vec(), (1, 1, h, w), &self.dev)?;
            Ok((self.belief_embedding(&bt)?, self.belief_tokens(&bt)?))
        };
        run().map_err(ce)
    }

    /// One step with precomputed encodings (broadcast over the batch).
    pub fn step(&self, x: &[f32], b: usize, t: usize, k: f32, enc: &(Tensor, Tensor)) -> Result<Vec<f32>> {
        let run = || -> R<Vec<f32>> {
            let xt = Tensor::from_vec(x.to_vec(), (b, t, self.config.transition_dim), &self.dev)?;
            let emb = enc.0.repeat((b, 1))?;
            let tokens = enc.1.repeat((b, 1, 1))?;
            self.forward_encoded(&xt, k, &emb, &tokens)?.flatten_all()?.to_vec1()
        };
        run().map_err(ce)
    }
}

/// Conv2d 3x3, stride 2, padding 1, as a sum over the nine taps of strided views times the
/// tap's (Cout, Cin) matrix. candle 0.9.2's own `conv2d` gives wrong results for some
/// shapes on the CPU (e.g. Cin 8 on an 8 x 8 input with stride 2), so the reference does
/// not use it.
pub fn conv2d_3x3_s2(x: &Tensor, w: &Tensor) -> R<Tensor> {
    let (b, c, h, wd) = x.dims4()?;
    let co = w.dims4()?.0;
    let (ho, wo) = ((h - 1) / 2 + 1, (wd - 1) / 2 + 1);
    let xp = x.pad_with_zeros(2, 1, 2)?.pad_with_zeros(3, 1, 2)?;
    let mut acc: Option<Tensor> = None;
    for ky in 0..3 {
        let rows =
            xp.narrow(2, (ky / 2) * 2, 2 * ho)?.reshape((b, c, ho, 2, wd + 3))?.narrow(3, ky % 2, 1)?.squeeze(3)?;
        for kx in 0..3 {
            let tap =
                rows.narrow(3, (kx / 2) * 2, 2 * wo)?.reshape((b, c, ho, wo, 2))?.narrow(4, kx % 2, 1)?.squeeze(4)?;
            let wk = w.narrow(2, ky, 1)?.narrow(3, kx, 1)?.reshape((co, c))?;
            let y = wk.broadcast_matmul(&tap.reshape((b, c, ho * wo))?)?;
            acc = Some(match acc {
                None => y,
                Some(a) => (a + y)?,
            });
        }
    }
    acc.expect("nine taps").reshape((b, co, ho, wo))
}

/// PyTorch's AdaptiveAvgPool2d to (g, g): bins [floor(i In / g), ceil((i + 1) In / g)).
pub fn adaptive_avg_pool2d(x: &Tensor, g: usize) -> R<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    if h == g && w == g {
        return Ok(x.clone());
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
