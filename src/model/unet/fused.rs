//! The network's element-wise chains as single candle ops with hand-written backwards: Mish,
//! bias + Mish (the belief encoders' convolutions) and GroupNorm (+ Mish) (every Conv1dBlock).
//! Built from candle's stock ops each of these is 9-12 tensors forward and about twice that
//! backward, every one a fresh allocation the size of the activation; on the CPU a training
//! step spent most of its time in those allocations' page faults and in the element-wise
//! passes rather than in its matmuls. Here each is one pass forward and one backward.
//!
//! CPU only (as the im2col op is); on another device the same functions fall back to the
//! composite of stock ops, which computes the same values.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Shape, Tensor, WithDType, D};
use num_traits::Float;
use rayon::prelude::*;

type R<T> = std::result::Result<T, candle_core::Error>;

static STOCK_OPS: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Makes every function here compute with the composite of candle's stock ops instead of the
/// fused op (process-wide; for `bench train --stock-ops`, which measures the two in one run).
pub fn use_stock_ops(on: bool) {
    STOCK_OPS.store(on, std::sync::atomic::Ordering::Relaxed);
}

/// Whether the fused op serves tensors on `dev`.
pub(crate) fn fused_on(dev: &candle_core::Device) -> bool {
    dev.is_cpu() && !STOCK_OPS.load(std::sync::atomic::Ordering::Relaxed)
}

fn err(m: impl Into<String>) -> candle_core::Error {
    candle_core::Error::Msg(m.into())
}

fn slice<'a, T: WithDType>(v: &'a [T], l: &Layout, what: &str) -> R<&'a [T]> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => Err(err(format!("{what} needs a contiguous input"))),
    }
}

/// Above this, mish(x) = x and mish'(x) = 1 in f32 and f64 alike (tanh(softplus(20)) = 1 - 8e-18).
const LINEAR_ABOVE: f64 = 20.0;

/// mish(x) = x tanh(softplus(x)) with one exp: for n = e^x, tanh(log(1 + n)) = w / (w + 2)
/// where w = n (n + 2).
#[inline]
pub fn mish_scalar<T: Float>(x: T) -> T {
    if x > T::from(LINEAR_ABOVE).unwrap() {
        return x;
    }
    let n = x.exp();
    let w = n * (n + T::from(2.0).unwrap());
    x * w / (w + T::from(2.0).unwrap())
}

/// (mish(x), mish'(x)): d/dx [w / (w + 2)] = 4 n (n + 1) / (w + 2)^2.
#[inline]
pub fn mish_and_slope<T: Float>(x: T) -> (T, T) {
    if x > T::from(LINEAR_ABOVE).unwrap() {
        return (x, T::one());
    }
    let two = T::from(2.0).unwrap();
    let n = x.exp();
    let w = n * (n + two);
    let d = w + two;
    let t = w / d;
    (x * t, t + x * T::from(4.0).unwrap() * n * (n + T::one()) / (d * d))
}

/// Applies `f` to f32 or f64 storage.
macro_rules! float_storage {
    ($s:expr, $what:expr, |$v:ident| $body:expr) => {
        match $s {
            CpuStorage::F32($v) => CpuStorage::F32($body),
            CpuStorage::F64($v) => CpuStorage::F64($body),
            _ => return Err(err(format!("{}: f32 or f64 only", $what))),
        }
    };
}

const CHUNK: usize = 1 << 14;

fn par_map<T: Float + Send + Sync>(x: &[T], f: impl Fn(T) -> T + Sync) -> Vec<T> {
    let mut out = vec![T::zero(); x.len()];
    out.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(o, x)| {
        for (o, &x) in o.iter_mut().zip(x) {
            *o = f(x);
        }
    });
    out
}

struct Mish;
struct MishGrad;

impl CustomOp1 for Mish {
    fn name(&self) -> &'static str {
        "mish"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> R<(CpuStorage, Shape)> {
        let out = float_storage!(s, "mish", |v| par_map(slice(v, l, "mish")?, mish_scalar));
        Ok((out, l.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> R<Option<Tensor>> {
        Ok(Some(arg.contiguous()?.apply_op2_no_bwd(&grad.contiguous()?, &MishGrad)?))
    }
}

fn mish_grad<T: Float + Send + Sync>(x: &[T], g: &[T]) -> Vec<T> {
    let mut out = vec![T::zero(); x.len()];
    out.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK).zip(g.par_chunks(CHUNK))).for_each(|(o, (x, g))| {
        for i in 0..o.len() {
            o[i] = g[i] * mish_and_slope(x[i]).1;
        }
    });
    out
}

impl CustomOp2 for MishGrad {
    fn name(&self) -> &'static str {
        "mish-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> R<(CpuStorage, Shape)> {
        let out = match (s1, s2) {
            (CpuStorage::F32(x), CpuStorage::F32(g)) => {
                CpuStorage::F32(mish_grad(slice(x, l1, "mish")?, slice(g, l2, "mish")?))
            }
            (CpuStorage::F64(x), CpuStorage::F64(g)) => {
                CpuStorage::F64(mish_grad(slice(x, l1, "mish")?, slice(g, l2, "mish")?))
            }
            _ => return Err(err("mish backward: f32 or f64 of one dtype")),
        };
        Ok((out, l1.shape().clone()))
    }
}

/// The composite of candle's ops, for devices without the fused ops and for tests.
pub fn mish_composite(x: &Tensor) -> R<Tensor> {
    let sp = (x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?)?;
    x * sp.tanh()?
}

/// mish(x) = x tanh(softplus(x)).
pub fn mish(x: &Tensor) -> R<Tensor> {
    if !fused_on(x.device()) {
        return mish_composite(x);
    }
    x.contiguous()?.apply_op1(Mish)
}

/// Rows of x (B, C, L...) as (B, C, L) with L the product of the trailing dimensions.
fn bcl(shape: &Shape, what: &str) -> R<(usize, usize, usize)> {
    let d = shape.dims();
    if d.len() < 2 {
        return Err(err(format!("{what}: needs (B, C, ...), got {d:?}")));
    }
    Ok((d[0], d[1], d[2..].iter().product()))
}

/// mish(x + bias[c]) for x (B, C, ...), bias (C).
struct BiasMish;
/// (x, bias, grad) -> [dx (B C L), dbias (C)] packed in one vector.
struct BiasMishGrad;

fn bias_mish_fwd<T: Float + Send + Sync>(x: &[T], bias: &[T], c: usize, l: usize) -> Vec<T> {
    let mut out = vec![T::zero(); x.len()];
    out.par_chunks_mut(l).zip(x.par_chunks(l)).enumerate().for_each(|(row, (o, x))| {
        let b = bias[row % c];
        for (o, &x) in o.iter_mut().zip(x) {
            *o = mish_scalar(x + b);
        }
    });
    out
}

fn bias_mish_bwd<T: Float + Send + Sync>(x: &[T], bias: &[T], g: &[T], c: usize, l: usize) -> Vec<T> {
    let n = x.len();
    let mut out = vec![T::zero(); n + c];
    let (dx, _) = out.split_at_mut(n);
    let row_sums: Vec<T> = dx
        .par_chunks_mut(l)
        .zip(x.par_chunks(l).zip(g.par_chunks(l)))
        .enumerate()
        .map(|(row, (dx, (x, g)))| {
            let b = bias[row % c];
            let mut s = T::zero();
            for i in 0..dx.len() {
                dx[i] = g[i] * mish_and_slope(x[i] + b).1;
                s = s + dx[i];
            }
            s
        })
        .collect();
    for (row, s) in row_sums.into_iter().enumerate() {
        out[n + row % c] = out[n + row % c] + s;
    }
    out
}

impl CustomOp2 for BiasMish {
    fn name(&self) -> &'static str {
        "bias-mish"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> R<(CpuStorage, Shape)> {
        let (_, c, l) = bcl(l1.shape(), "bias-mish")?;
        let out = match (s1, s2) {
            (CpuStorage::F32(x), CpuStorage::F32(b)) => {
                CpuStorage::F32(bias_mish_fwd(slice(x, l1, "bias-mish")?, slice(b, l2, "bias-mish")?, c, l))
            }
            (CpuStorage::F64(x), CpuStorage::F64(b)) => {
                CpuStorage::F64(bias_mish_fwd(slice(x, l1, "bias-mish")?, slice(b, l2, "bias-mish")?, c, l))
            }
            _ => return Err(err("bias-mish: f32 or f64 of one dtype")),
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, bias: &Tensor, _res: &Tensor, grad: &Tensor) -> R<(Option<Tensor>, Option<Tensor>)> {
        let n = x.elem_count();
        let c = bias.elem_count();
        let packed = x.contiguous()?.apply_op3_no_bwd(&bias.contiguous()?, &grad.contiguous()?, &BiasMishGrad)?;
        Ok((Some(packed.narrow(0, 0, n)?.reshape(x.shape())?), Some(packed.narrow(0, n, c)?.reshape(bias.shape())?)))
    }
}

impl CustomOp3 for BiasMishGrad {
    fn name(&self) -> &'static str {
        "bias-mish-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> R<(CpuStorage, Shape)> {
        let (_, c, l) = bcl(l1.shape(), "bias-mish")?;
        let w = "bias-mish backward";
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(x), CpuStorage::F32(b), CpuStorage::F32(g)) => {
                CpuStorage::F32(bias_mish_bwd(slice(x, l1, w)?, slice(b, l2, w)?, slice(g, l3, w)?, c, l))
            }
            (CpuStorage::F64(x), CpuStorage::F64(b), CpuStorage::F64(g)) => {
                CpuStorage::F64(bias_mish_bwd(slice(x, l1, w)?, slice(b, l2, w)?, slice(g, l3, w)?, c, l))
            }
            _ => return Err(err("bias-mish backward: f32 or f64 of one dtype")),
        };
        Ok((out, Shape::from(l1.shape().elem_count() + c)))
    }
}

/// mish(x + bias[c]) for x (B, C, ...) and bias (C).
pub fn bias_mish(x: &Tensor, bias: &Tensor) -> R<Tensor> {
    let (_, c, _) = bcl(x.shape(), "bias-mish")?;
    if bias.elem_count() != c {
        return Err(err(format!("bias-mish: {} biases for {c} channels", bias.elem_count())));
    }
    if !fused_on(x.device()) {
        let mut bshape = vec![c];
        bshape.resize(x.rank() - 1, 1);
        return mish_composite(&x.broadcast_add(&bias.reshape(bshape)?)?);
    }
    x.contiguous()?.apply_op2(&bias.contiguous()?, BiasMish)
}

/// GroupNorm of x (B, C, L...) over C / groups channels x L, eps 1e-5 (biased variance), with
/// its affine (weight, bias of C), then Mish if `mish`.
#[derive(Clone, Copy)]
struct GroupNorm {
    groups: usize,
    mish: bool,
}

/// (x, weight, bias) -> [dx, dweight, dbias]; the incoming gradient rides in the op itself.
struct GroupNormGrad {
    op: GroupNorm,
    grad: Tensor,
}

const GN_EPS: f64 = 1e-5;

/// Mean and 1 / sqrt(var + eps) of one group's values.
fn group_stats<T: Float>(x: &[T]) -> (T, T) {
    let n = T::from(x.len()).unwrap();
    let mean = x.iter().fold(T::zero(), |a, &v| a + v) / n;
    let var = x.iter().fold(T::zero(), |a, &v| a + (v - mean) * (v - mean)) / n;
    (mean, (var + T::from(GN_EPS).unwrap()).sqrt().recip())
}

impl GroupNorm {
    fn dims(&self, shape: &Shape) -> R<(usize, usize, usize, usize)> {
        let (b, c, l) = bcl(shape, "group-norm")?;
        if self.groups == 0 || c % self.groups != 0 {
            return Err(err(format!("group-norm: {c} channels do not split into {} groups", self.groups)));
        }
        Ok((b, c, l, c / self.groups))
    }

    fn fwd<T: Float + Send + Sync>(&self, x: &[T], w: &[T], bias: &[T], c: usize, l: usize, cg: usize) -> Vec<T> {
        let g = cg * l;
        let mut out = vec![T::zero(); x.len()];
        out.par_chunks_mut(g).zip(x.par_chunks(g)).enumerate().for_each(|(bg, (o, x))| {
            let (mean, rstd) = group_stats(x);
            let c0 = (bg % (c / cg)) * cg;
            for j in 0..cg {
                let (a, s) = (w[c0 + j] * rstd, bias[c0 + j] - w[c0 + j] * rstd * mean);
                for i in j * l..(j + 1) * l {
                    let y = x[i] * a + s;
                    o[i] = if self.mish { mish_scalar(y) } else { y };
                }
            }
        });
        out
    }

    fn bwd<T: Float + Send + Sync>(
        &self,
        x: &[T],
        w: &[T],
        bias: &[T],
        gz: &[T],
        c: usize,
        l: usize,
        cg: usize,
    ) -> Vec<T> {
        let (n, g) = (x.len(), cg * l);
        let mut out = vec![T::zero(); n + 2 * c];
        let (dx, _) = out.split_at_mut(n);
        // per (b, group): the per-channel (dweight, dbias) partial sums
        let partial: Vec<Vec<(T, T)>> = dx
            .par_chunks_mut(g)
            .zip(x.par_chunks(g).zip(gz.par_chunks(g)))
            .enumerate()
            .map(|(bg, (dx, (x, gz)))| {
                let (mean, rstd) = group_stats(x);
                let c0 = (bg % (c / cg)) * cg;
                let mut sums = Vec::with_capacity(cg);
                let (mut s1, mut s2) = (T::zero(), T::zero());
                for j in 0..cg {
                    let (wj, bj) = (w[c0 + j], bias[c0 + j]);
                    let (mut dw, mut db) = (T::zero(), T::zero());
                    for i in j * l..(j + 1) * l {
                        let xhat = (x[i] - mean) * rstd;
                        let gy = if self.mish { gz[i] * mish_and_slope(xhat * wj + bj).1 } else { gz[i] };
                        dw = dw + gy * xhat;
                        db = db + gy;
                        let gx = gy * wj; // gradient of xhat
                        dx[i] = gx;
                        s1 = s1 + gx;
                        s2 = s2 + gx * xhat;
                    }
                    sums.push((dw, db));
                }
                let inv = T::from(g).unwrap().recip();
                let (m1, m2) = (s1 * inv, s2 * inv);
                for i in 0..g {
                    let xhat = (x[i] - mean) * rstd;
                    dx[i] = rstd * (dx[i] - m1 - xhat * m2);
                }
                sums
            })
            .collect();
        for (bg, sums) in partial.into_iter().enumerate() {
            let c0 = (bg % (c / cg)) * cg;
            for (j, (dw, db)) in sums.into_iter().enumerate() {
                out[n + c0 + j] = out[n + c0 + j] + dw;
                out[n + c + c0 + j] = out[n + c + c0 + j] + db;
            }
        }
        out
    }
}

impl CustomOp3 for GroupNorm {
    fn name(&self) -> &'static str {
        "group-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> R<(CpuStorage, Shape)> {
        let (_, c, l, cg) = self.dims(l1.shape())?;
        let w = "group-norm";
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(x), CpuStorage::F32(a), CpuStorage::F32(b)) => {
                CpuStorage::F32(self.fwd(slice(x, l1, w)?, slice(a, l2, w)?, slice(b, l3, w)?, c, l, cg))
            }
            (CpuStorage::F64(x), CpuStorage::F64(a), CpuStorage::F64(b)) => {
                CpuStorage::F64(self.fwd(slice(x, l1, w)?, slice(a, l2, w)?, slice(b, l3, w)?, c, l, cg))
            }
            _ => return Err(err("group-norm: f32 or f64 of one dtype")),
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> R<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, c) = (x.elem_count(), weight.elem_count());
        let op = GroupNormGrad { op: *self, grad: grad.contiguous()? };
        let packed = x.contiguous()?.apply_op3_no_bwd(&weight.contiguous()?, &bias.contiguous()?, &op)?;
        Ok((
            Some(packed.narrow(0, 0, n)?.reshape(x.shape())?),
            Some(packed.narrow(0, n, c)?.reshape(weight.shape())?),
            Some(packed.narrow(0, n + c, c)?.reshape(bias.shape())?),
        ))
    }
}

impl CustomOp3 for GroupNormGrad {
    fn name(&self) -> &'static str {
        "group-norm-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> R<(CpuStorage, Shape)> {
        let (_, c, l, cg) = self.op.dims(l1.shape())?;
        let w = "group-norm backward";
        let (gs, gl) = self.grad.storage_and_layout();
        let gs = match &*gs {
            candle_core::Storage::Cpu(s) => s,
            _ => return Err(err("group-norm backward: the gradient is not on the CPU")),
        };
        let out = match (s1, s2, s3, gs) {
            (CpuStorage::F32(x), CpuStorage::F32(a), CpuStorage::F32(b), CpuStorage::F32(g)) => CpuStorage::F32(
                self.op.bwd(slice(x, l1, w)?, slice(a, l2, w)?, slice(b, l3, w)?, slice(g, gl, w)?, c, l, cg),
            ),
            (CpuStorage::F64(x), CpuStorage::F64(a), CpuStorage::F64(b), CpuStorage::F64(g)) => CpuStorage::F64(
                self.op.bwd(slice(x, l1, w)?, slice(a, l2, w)?, slice(b, l3, w)?, slice(g, gl, w)?, c, l, cg),
            ),
            _ => return Err(err("group-norm backward: f32 or f64 of one dtype")),
        };
        Ok((out, Shape::from(l1.shape().elem_count() + 2 * c)))
    }
}

/// The composite of candle's ops (for other devices and for tests).
pub fn group_norm_composite(x: &Tensor, weight: &Tensor, bias: &Tensor, groups: usize, with_mish: bool) -> R<Tensor> {
    let shape = x.shape().clone();
    let (b, c, l) = bcl(&shape, "group-norm")?;
    let xg = x.reshape((b, groups, (c / groups) * l))?;
    let mean = xg.mean_keepdim(D::Minus1)?;
    let xc = xg.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
    let xn = xc.broadcast_div(&(var + GN_EPS)?.sqrt()?)?.reshape((b, c, l))?;
    let y = xn.broadcast_mul(&weight.reshape(((), 1))?)?.broadcast_add(&bias.reshape(((), 1))?)?.reshape(shape)?;
    if with_mish {
        mish_composite(&y)
    } else {
        Ok(y)
    }
}

/// GroupNorm of x (B, C, ...) in `groups` groups with its affine, then Mish if `with_mish`.
pub fn group_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, groups: usize, with_mish: bool) -> R<Tensor> {
    let op = GroupNorm { groups, mish: with_mish };
    let (_, c, _, _) = op.dims(x.shape())?;
    if weight.elem_count() != c || bias.elem_count() != c {
        return Err(err(format!("group-norm: weight and bias of {c} channels expected")));
    }
    if !fused_on(x.device()) {
        return group_norm_composite(x, weight, bias, groups, with_mish);
    }
    x.contiguous()?.apply_op3(&weight.contiguous()?, &bias.contiguous()?, op)
}

/// The residual block's conditioning of h (B, C, T): (h + shift) (1 + gamma) + beta, with
/// shift (B, C) the time MLP's output and film (B, 2C) = [gamma, beta].
struct Film;
/// (h, shift, film) and the gradient -> [dh (B C T), dshift (B C), dfilm (B 2C)].
struct FilmGrad(Tensor);

fn film_fwd<T: Float + Send + Sync>(h: &[T], shift: &[T], film: &[T], c: usize, t: usize) -> Vec<T> {
    let mut out = vec![T::zero(); h.len()];
    out.par_chunks_mut(t).zip(h.par_chunks(t)).enumerate().for_each(|(row, (o, h))| {
        let (b, ch) = (row / c, row % c);
        let (s, g, be) = (shift[row], T::one() + film[b * 2 * c + ch], film[b * 2 * c + c + ch]);
        for (o, &h) in o.iter_mut().zip(h) {
            *o = (h + s) * g + be;
        }
    });
    out
}

fn film_bwd<T: Float + Send + Sync>(h: &[T], shift: &[T], film: &[T], gz: &[T], c: usize, t: usize) -> Vec<T> {
    let n = h.len();
    let rows = n / t;
    let mut out = vec![T::zero(); n + 3 * rows];
    let (dh, rest) = out.split_at_mut(n);
    let sums: Vec<(T, T, T)> = dh
        .par_chunks_mut(t)
        .zip(h.par_chunks(t).zip(gz.par_chunks(t)))
        .enumerate()
        .map(|(row, (dh, (h, gz)))| {
            let (b, ch) = (row / c, row % c);
            let (s, g) = (shift[row], T::one() + film[b * 2 * c + ch]);
            let (mut dshift, mut dgamma, mut dbeta) = (T::zero(), T::zero(), T::zero());
            for i in 0..t {
                dh[i] = gz[i] * g;
                dshift = dshift + dh[i];
                dgamma = dgamma + gz[i] * (h[i] + s);
                dbeta = dbeta + gz[i];
            }
            (dshift, dgamma, dbeta)
        })
        .collect();
    let (dshift, dfilm) = rest.split_at_mut(rows);
    for (row, (ds, dg, db)) in sums.into_iter().enumerate() {
        let (b, ch) = (row / c, row % c);
        dshift[row] = ds;
        dfilm[b * 2 * c + ch] = dg;
        dfilm[b * 2 * c + c + ch] = db;
    }
    out
}

fn film_dims(h: &Shape, shift: &Shape, film: &Shape) -> R<(usize, usize, usize)> {
    let (b, c, t) = bcl(h, "film")?;
    if shift.elem_count() != b * c || film.elem_count() != 2 * b * c {
        return Err(err(format!("film: shift {shift:?} and film {film:?} do not fit h {h:?}")));
    }
    Ok((b, c, t))
}

impl CustomOp3 for Film {
    fn name(&self) -> &'static str {
        "film"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> R<(CpuStorage, Shape)> {
        let (_, c, t) = film_dims(l1.shape(), l2.shape(), l3.shape())?;
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(h), CpuStorage::F32(s), CpuStorage::F32(f)) => {
                CpuStorage::F32(film_fwd(slice(h, l1, "film")?, slice(s, l2, "film")?, slice(f, l3, "film")?, c, t))
            }
            (CpuStorage::F64(h), CpuStorage::F64(s), CpuStorage::F64(f)) => {
                CpuStorage::F64(film_fwd(slice(h, l1, "film")?, slice(s, l2, "film")?, slice(f, l3, "film")?, c, t))
            }
            _ => return Err(err("film: f32 or f64 of one dtype")),
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        h: &Tensor,
        shift: &Tensor,
        film: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> R<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, bc) = (h.elem_count(), shift.elem_count());
        let op = FilmGrad(grad.contiguous()?);
        let packed = h.contiguous()?.apply_op3_no_bwd(&shift.contiguous()?, &film.contiguous()?, &op)?;
        Ok((
            Some(packed.narrow(0, 0, n)?.reshape(h.shape())?),
            Some(packed.narrow(0, n, bc)?.reshape(shift.shape())?),
            Some(packed.narrow(0, n + bc, 2 * bc)?.reshape(film.shape())?),
        ))
    }
}

impl CustomOp3 for FilmGrad {
    fn name(&self) -> &'static str {
        "film-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> R<(CpuStorage, Shape)> {
        let (_, c, t) = film_dims(l1.shape(), l2.shape(), l3.shape())?;
        let w = "film backward";
        let (gs, gl) = self.0.storage_and_layout();
        let out = match (s1, s2, s3, &*gs) {
            (
                CpuStorage::F32(h),
                CpuStorage::F32(s),
                CpuStorage::F32(f),
                candle_core::Storage::Cpu(CpuStorage::F32(g)),
            ) => {
                CpuStorage::F32(film_bwd(slice(h, l1, w)?, slice(s, l2, w)?, slice(f, l3, w)?, slice(g, gl, w)?, c, t))
            }
            (
                CpuStorage::F64(h),
                CpuStorage::F64(s),
                CpuStorage::F64(f),
                candle_core::Storage::Cpu(CpuStorage::F64(g)),
            ) => {
                CpuStorage::F64(film_bwd(slice(h, l1, w)?, slice(s, l2, w)?, slice(f, l3, w)?, slice(g, gl, w)?, c, t))
            }
            _ => return Err(err("film backward: f32 or f64 of one dtype, on the CPU")),
        };
        Ok((out, Shape::from(l1.shape().elem_count() + 3 * (l2.shape().elem_count()))))
    }
}

/// (h + shift) (1 + gamma) + beta for h (B, C, T), shift (B, C), film (B, 2C) = [gamma, beta].
pub fn film(h: &Tensor, shift: &Tensor, film: &Tensor) -> R<Tensor> {
    film_dims(h.shape(), shift.shape(), film.shape())?;
    if !fused_on(h.device()) {
        return film_composite(h, shift, film);
    }
    h.contiguous()?.apply_op3(&shift.contiguous()?, &film.contiguous()?, Film)
}

/// The composite of candle's ops (for other devices and for tests).
pub fn film_composite(h: &Tensor, shift: &Tensor, film: &Tensor) -> R<Tensor> {
    let c = h.dims()[1];
    let gamma = film.narrow(1, 0, c)?.unsqueeze(2)?;
    let beta = film.narrow(1, c, c)?.unsqueeze(2)?;
    h.broadcast_add(&shift.unsqueeze(2)?)?.broadcast_mul(&(gamma + 1.0)?)?.broadcast_add(&beta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use rand::{Rng, SeedableRng};

    fn rand_vec(n: usize, scale: f64, seed: u64) -> Vec<f64> {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| r.random_range(-1.0..1.0) * scale).collect()
    }

    fn close(a: &Tensor, b: &Tensor, atol: f64, rtol: f64) {
        let a: Vec<f64> = a.flatten_all().unwrap().to_dtype(DType::F64).unwrap().to_vec1().unwrap();
        let b: Vec<f64> = b.flatten_all().unwrap().to_dtype(DType::F64).unwrap().to_vec1().unwrap();
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!((x - y).abs() <= atol + rtol * y.abs(), "element {i}: {x} against {y}");
        }
    }

    #[test]
    fn mish_matches_the_composite_over_its_whole_range() {
        let xs: Vec<f64> =
            (-4000..=4000).map(|i| i as f64 * 0.01).chain([-80.0, -30.0, 19.99, 20.01, 50.0, 90.0]).collect();
        for &x in &xs {
            let reference = x * (x.max(0.0) + (-x.abs()).exp().ln_1p()).tanh();
            assert!((mish_scalar(x) - reference).abs() <= 1e-12 * (1.0 + reference.abs()), "mish({x})");
            let h = 1e-6;
            let fd = (mish_scalar(x + h) - mish_scalar(x - h)) / (2.0 * h);
            assert!((mish_and_slope(x).1 - fd).abs() <= 1e-6, "mish'({x}): {} against {fd}", mish_and_slope(x).1);
            let f = mish_scalar(x as f32) as f64;
            assert!((f - reference).abs() <= 1e-6 * (1.0 + reference.abs()), "f32 mish({x})");
        }
    }

    /// Forward and every gradient of `fused` against `composite` through candle's autograd,
    /// on a random input, in f32 and f64.
    fn against_composite(
        shape: &[usize],
        c: usize,
        fused: impl Fn(&Tensor, &Tensor, &Tensor) -> R<Tensor>,
        composite: impl Fn(&Tensor, &Tensor, &Tensor) -> R<Tensor>,
        seed: u64,
    ) {
        let n: usize = shape.iter().product();
        for dtype in [DType::F64, DType::F32] {
            let (atol, rtol) = if dtype == DType::F64 { (1e-11, 1e-9) } else { (2e-5, 2e-4) };
            let dev = Device::Cpu;
            let mk = |v: Vec<f64>, s: &[usize]| {
                Var::from_tensor(&Tensor::from_vec(v, s, &dev).unwrap().to_dtype(dtype).unwrap()).unwrap()
            };
            let x = mk(rand_vec(n, 3.0, seed), shape);
            let w = mk(rand_vec(c, 1.5, seed + 1), &[c]);
            let b = mk(rand_vec(c, 1.0, seed + 2), &[c]);
            // a random linear functional of the output, so every output element matters
            let probe = Tensor::from_vec(rand_vec(n, 1.0, seed + 3), shape, &dev).unwrap().to_dtype(dtype).unwrap();
            let run = |f: &dyn Fn(&Tensor, &Tensor, &Tensor) -> R<Tensor>| {
                let y = f(x.as_tensor(), w.as_tensor(), b.as_tensor()).unwrap();
                let grads = (&y * &probe).unwrap().sum_all().unwrap().backward().unwrap();
                let g = |v: &Var| grads.get(v.as_tensor()).cloned();
                (y, g(&x), g(&w), g(&b))
            };
            let (y1, gx1, gw1, gb1) = run(&fused);
            let (y2, gx2, gw2, gb2) = run(&composite);
            close(&y1, &y2, atol, rtol);
            close(gx1.as_ref().unwrap(), gx2.as_ref().unwrap(), atol, rtol);
            for (a, b) in [(gw1, gw2), (gb1, gb2)] {
                match (a, b) {
                    (Some(a), Some(b)) => close(&a, &b, atol * n as f64, rtol),
                    (None, None) => {}
                    (a, b) => panic!("gradient present in one only: {} {}", a.is_some(), b.is_some()),
                }
            }
        }
    }

    #[test]
    fn fused_mish_and_its_gradient_match_the_composite() {
        against_composite(&[3, 5, 7], 5, |x, _, _| mish(x), |x, _, _| mish_composite(x), 11);
    }

    #[test]
    fn bias_mish_and_its_gradients_match_the_composite() {
        let composite = |x: &Tensor, _: &Tensor, b: &Tensor| mish_composite(&x.broadcast_add(&b.reshape((4, 1, 1))?)?);
        against_composite(&[2, 4, 3, 5], 4, |x, _, b| bias_mish(x, b), composite, 21);
    }

    #[test]
    fn group_norm_and_its_gradients_match_the_composite_with_and_without_mish() {
        for (m, seed) in [(false, 31), (true, 41)] {
            against_composite(
                &[3, 8, 9],
                8,
                |x, w, b| group_norm(x, w, b, 4, m),
                |x, w, b| group_norm_composite(x, w, b, 4, m),
                seed,
            );
        }
    }

    #[test]
    fn film_and_its_gradients_match_the_composite() {
        // h (2, 3, 4); shift (2, 3) and film (2, 6) ride in the "weight" and "bias" slots
        let dev = Device::Cpu;
        for dtype in [DType::F64, DType::F32] {
            let mk = |v: Vec<f64>, s: &[usize]| {
                Var::from_tensor(&Tensor::from_vec(v, s, &dev).unwrap().to_dtype(dtype).unwrap()).unwrap()
            };
            let h = mk(rand_vec(24, 2.0, 61), &[2, 3, 4]);
            let s = mk(rand_vec(6, 1.0, 62), &[2, 3]);
            let f = mk(rand_vec(12, 1.0, 63), &[2, 6]);
            let probe = Tensor::from_vec(rand_vec(24, 1.0, 64), &[2, 3, 4], &dev).unwrap().to_dtype(dtype).unwrap();
            let run = |op: &dyn Fn(&Tensor, &Tensor, &Tensor) -> R<Tensor>| {
                let y = op(h.as_tensor(), s.as_tensor(), f.as_tensor()).unwrap();
                let g = (&y * &probe).unwrap().sum_all().unwrap().backward().unwrap();
                let v = [h.as_tensor(), s.as_tensor(), f.as_tensor()].map(|t| g.get(t).unwrap().clone());
                (y, v)
            };
            let (y1, g1) = run(&film);
            let (y2, g2) = run(&film_composite);
            close(&y1, &y2, 1e-6, 1e-5);
            for (a, b) in g1.iter().zip(&g2) {
                close(a, b, 1e-5, 1e-5);
            }
        }
    }

    #[test]
    fn group_norm_gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        let (shape, c) = ([2usize, 6, 5], 6);
        let n = 60;
        let xv = rand_vec(n, 2.0, 51);
        let wv = rand_vec(c, 1.0, 52);
        let bv = rand_vec(c, 1.0, 53);
        let probe = Tensor::from_vec(rand_vec(n, 1.0, 54), &shape, &dev).unwrap();
        let loss = |xv: &[f64], wv: &[f64]| -> f64 {
            let x = Tensor::from_vec(xv.to_vec(), &shape, &dev).unwrap();
            let w = Tensor::from_vec(wv.to_vec(), c, &dev).unwrap();
            let b = Tensor::from_vec(bv.clone(), c, &dev).unwrap();
            (group_norm(&x, &w, &b, 3, true).unwrap() * &probe).unwrap().sum_all().unwrap().to_scalar().unwrap()
        };
        let x = Var::from_tensor(&Tensor::from_vec(xv.clone(), &shape, &dev).unwrap()).unwrap();
        let w = Var::from_tensor(&Tensor::from_vec(wv.clone(), c, &dev).unwrap()).unwrap();
        let b = Tensor::from_vec(bv.clone(), c, &dev).unwrap();
        let y = group_norm(x.as_tensor(), w.as_tensor(), &b, 3, true).unwrap();
        let grads = (y * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        let gx: Vec<f64> = grads.get(x.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let gw: Vec<f64> = grads.get(w.as_tensor()).unwrap().to_vec1().unwrap();
        let h = 1e-6;
        for i in (0..n).step_by(7) {
            let (mut p, mut m) = (xv.clone(), xv.clone());
            p[i] += h;
            m[i] -= h;
            let fd = (loss(&p, &wv) - loss(&m, &wv)) / (2.0 * h);
            assert!((gx[i] - fd).abs() <= 1e-6 * (1.0 + fd.abs()), "dx[{i}]: {} against {fd}", gx[i]);
        }
        for j in 0..c {
            let (mut p, mut m) = (wv.clone(), wv.clone());
            p[j] += h;
            m[j] -= h;
            let fd = (loss(&xv, &p) - loss(&xv, &m)) / (2.0 * h);
            assert!((gw[j] - fd).abs() <= 1e-6 * (1.0 + fd.abs()), "dweight[{j}]: {} against {fd}", gw[j]);
        }
    }
}
