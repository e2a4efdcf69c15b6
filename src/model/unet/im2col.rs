//! im2col as one candle op with a hand-written backward (col2im), so that a convolution is
//! this op and one matmul. candle 0.9.2's CPU `conv1d` computes the kernel's gradient wrongly
//! for batches above one and `conv_transpose1d` has no backward; building im2col out of
//! narrowed views instead works but is slow to differentiate: every view's backward
//! allocates and adds a zero-padded copy of the whole input (a third of a training step went
//! to those adds). Here the forward is one gather and the backward one scatter-add.

use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Shape, Tensor, WithDType};
use num_traits::Float;
use rayon::prelude::*;

type R<T> = std::result::Result<T, candle_core::Error>;

/// The window of a convolution over (H, W) (a 1-D one has H = 1, kh = 1, no row padding).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub kh: usize,
    pub kw: usize,
    pub stride_h: usize,
    pub stride_w: usize,
    pub pad_h: usize,
    pub pad_w: usize,
}

impl Window {
    pub fn one_d(k: usize, stride: usize, pad: usize) -> Self {
        Window { kh: 1, kw: k, stride_h: 1, stride_w: stride, pad_h: 0, pad_w: pad }
    }

    pub fn square(k: usize, stride: usize, pad: usize) -> Self {
        Window { kh: k, kw: k, stride_h: stride, stride_w: stride, pad_h: pad, pad_w: pad }
    }

    /// Output size for an input of `h` x `w`.
    pub fn out(&self, h: usize, w: usize) -> (usize, usize) {
        ((h + 2 * self.pad_h - self.kh) / self.stride_h + 1, (w + 2 * self.pad_w - self.kw) / self.stride_w + 1)
    }

    /// Calls `f(column row, first output position, first input index, count)` for every run
    /// of in-bounds taps of one channel: output positions q0.. q0 + count read input indices
    /// i0, i0 + stride_w, ... Column rows are (ky, kx) in order, positions row-major.
    fn runs(&self, h: usize, w: usize, mut f: impl FnMut(usize, usize, usize, usize)) {
        let (ho, wo) = self.out(h, w);
        let (sw, pw) = (self.stride_w, self.pad_w);
        for ky in 0..self.kh {
            for kx in 0..self.kw {
                let r = ky * self.kw + kx;
                // ix = ox sw + kx - pw must lie in [0, w)
                let lo = if pw > kx { (pw - kx).div_ceil(sw) } else { 0 };
                let hi = if w + pw > kx { (w + pw - kx).div_ceil(sw).min(wo) } else { 0 };
                if lo >= hi {
                    continue;
                }
                for oy in 0..ho {
                    let iy = (oy * self.stride_h + ky) as isize - self.pad_h as isize;
                    if iy < 0 || iy >= h as isize {
                        continue;
                    }
                    f(r, oy * wo + lo, iy as usize * w + lo * sw + kx - pw, hi - lo);
                }
            }
        }
    }
}

/// x (B, C, H, W) -> columns (C kh kw, B Ho Wo): the channel-major row order matches a
/// weight (Cout, C, kh, kw) reshaped to (Cout, C kh kw), and the batch lies along the columns
/// so that the convolution is one plain matmul whose weight gradient needs no reduction over
/// the batch.
#[derive(Clone, Copy)]
struct Im2col {
    win: Window,
    b: usize,
    c: usize,
    h: usize,
    w: usize,
}

/// The adjoint: columns (B, C kh kw, Ho Wo) summed back onto (B, C, H, W).
struct Col2im(Im2col);

fn slice<'a, T: WithDType>(v: &'a [T], l: &Layout) -> R<&'a [T]> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => Err(candle_core::Error::Msg("im2col needs a contiguous input".into())),
    }
}

impl Im2col {
    fn col_shape(&self) -> Shape {
        let (ho, wo) = self.win.out(self.h, self.w);
        Shape::from((self.c * self.win.kh * self.win.kw, self.b * ho * wo))
    }

    fn in_shape(&self) -> Shape {
        Shape::from((self.b, self.c, self.h, self.w))
    }

    fn gather<T: WithDType + Send + Sync>(&self, x: &[T]) -> Vec<T> {
        let (ho, wo) = self.win.out(self.h, self.w);
        let (kk, hw, p, bp) = (self.win.kh * self.win.kw, self.h * self.w, ho * wo, self.b * ho * wo);
        let mut out = vec![T::zero(); self.c * kk * bp];
        out.par_chunks_mut(kk * bp).enumerate().for_each(|(c, o)| {
            for b in 0..self.b {
                let src = &x[(b * self.c + c) * hw..(b * self.c + c + 1) * hw];
                let sw = self.win.stride_w;
                self.win.runs(self.h, self.w, |r, q0, i0, n| {
                    let dst = &mut o[r * bp + b * p + q0..r * bp + b * p + q0 + n];
                    if sw == 1 {
                        dst.copy_from_slice(&src[i0..i0 + n]);
                    } else {
                        for (d, s) in dst.iter_mut().zip(src[i0..].iter().step_by(sw)) {
                            *d = *s;
                        }
                    }
                });
            }
        });
        out
    }

    fn scatter<T: WithDType + Send + Sync>(&self, cols: &[T]) -> Vec<T> {
        let (ho, wo) = self.win.out(self.h, self.w);
        let (kk, hw, p, bp) = (self.win.kh * self.win.kw, self.h * self.w, ho * wo, self.b * ho * wo);
        let mut out = vec![T::zero(); self.b * self.c * hw];
        out.par_chunks_mut(hw).enumerate().for_each(|(bc, o)| {
            let (b, c) = (bc / self.c, bc % self.c);
            let src = &cols[c * kk * bp..(c + 1) * kk * bp];
            let sw = self.win.stride_w;
            self.win.runs(self.h, self.w, |r, q0, i0, n| {
                let from = &src[r * bp + b * p + q0..r * bp + b * p + q0 + n];
                if sw == 1 {
                    for (d, s) in o[i0..i0 + n].iter_mut().zip(from) {
                        *d += *s;
                    }
                } else {
                    for (d, s) in o[i0..].iter_mut().step_by(sw).zip(from) {
                        *d += *s;
                    }
                }
            });
        });
        out
    }
}

impl CustomOp1 for Im2col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> R<(CpuStorage, Shape)> {
        let out = match s {
            CpuStorage::F32(v) => CpuStorage::F32(self.gather(slice(v, l)?)),
            CpuStorage::F64(v) => CpuStorage::F64(self.gather(slice(v, l)?)),
            _ => return Err(candle_core::Error::Msg("im2col: f32 or f64 only".into())),
        };
        Ok((out, self.col_shape()))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad: &Tensor) -> R<Option<Tensor>> {
        Ok(Some(grad.contiguous()?.apply_op1(Col2im(*self))?))
    }
}

impl CustomOp1 for Col2im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> R<(CpuStorage, Shape)> {
        let out = match s {
            CpuStorage::F32(v) => CpuStorage::F32(self.0.scatter(slice(v, l)?)),
            CpuStorage::F64(v) => CpuStorage::F64(self.0.scatter(slice(v, l)?)),
            _ => return Err(candle_core::Error::Msg("col2im: f32 or f64 only".into())),
        };
        Ok((out, self.0.in_shape()))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad: &Tensor) -> R<Option<Tensor>> {
        Ok(Some(grad.contiguous()?.apply_op1(self.0)?))
    }
}

/// dst (m x n) = a (m x k) b (k x n), each matrix given by its pointer and (row, column)
/// strides in elements, on rayon's threads.
///
/// # Safety
/// Every element the strides address must lie inside its slice (the callers pass dense
/// matrices and their transposes, sized from the same dimensions).
unsafe fn gemm_into<T: Float + 'static>(
    (m, n, k): (usize, usize, usize),
    dst: &mut [T],
    a: (&[T], isize, isize),
    b: (&[T], isize, isize),
) {
    debug_assert!(dst.len() >= m * n);
    let par = if m * n * k > 1 << 16 {
        gemm::Parallelism::Rayon(rayon::current_num_threads())
    } else {
        gemm::Parallelism::None
    };
    // dst = 0 * dst + 1 * a b (dst not read)
    gemm::gemm(
        m,
        n,
        k,
        dst.as_mut_ptr(),
        1,
        n as isize,
        false,
        a.0.as_ptr(),
        a.2,
        a.1,
        b.0.as_ptr(),
        b.2,
        b.1,
        T::zero(),
        T::one(),
        false,
        false,
        false,
        par,
    )
}

/// A convolution as one op: im2col, one matmul and the bias, with its backward (the weight
/// and bias gradients and col2im of the columns' gradient) inside, so that the graph holds one
/// node a convolution instead of the six (im2col, matmul, reshape, transpose, copy, bias) whose
/// backwards each allocate and add a gradient the size of their tensor. The columns are
/// temporaries, gathered again in the backward instead of kept.
#[derive(Clone, Copy)]
struct Conv {
    win: Window,
    /// Output channels.
    co: usize,
}

/// (x, w, bias) -> [dx, dw, dbias]; the incoming gradient rides in the op.
struct ConvGrad {
    conv: Conv,
    grad: Tensor,
}

impl Conv {
    /// The im2col geometry of input shape (B, C, T) or (B, C, H, W).
    fn geometry(&self, x: &Shape) -> R<Im2col> {
        let (b, c, h, w) = match *x.dims() {
            [b, c, t] => (b, c, 1, t),
            [b, c, h, w] => (b, c, h, w),
            ref d => return Err(candle_core::Error::Msg(format!("conv: input of shape {d:?}"))),
        };
        Ok(Im2col { win: self.win, b, c, h, w })
    }

    fn out_shape(&self, x: &Shape) -> R<Shape> {
        let g = self.geometry(x)?;
        let (ho, wo) = self.win.out(g.h, g.w);
        Ok(if x.rank() == 3 { Shape::from((g.b, self.co, wo)) } else { Shape::from((g.b, self.co, ho, wo)) })
    }

    fn fwd<T: Float + WithDType + Send + Sync>(&self, g: &Im2col, x: &[T], w: &[T], bias: &[T]) -> Vec<T> {
        let (ho, wo) = self.win.out(g.h, g.w);
        let (p, kdim) = (ho * wo, g.c * self.win.kh * self.win.kw);
        let bp = g.b * p;
        let cols = g.gather(x);
        let mut yp = vec![T::zero(); self.co * bp];
        // SAFETY: w is (co, kdim), cols (kdim, bp), yp (co, bp), all dense
        unsafe { gemm_into((self.co, bp, kdim), &mut yp, (w, kdim as isize, 1), (&cols, bp as isize, 1)) };
        drop(cols);
        let mut out = vec![T::zero(); bp * self.co];
        out.par_chunks_mut(p).enumerate().for_each(|(row, o)| {
            let (b, c) = (row / self.co, row % self.co);
            let src = &yp[c * bp + b * p..c * bp + (b + 1) * p];
            for (o, &v) in o.iter_mut().zip(src) {
                *o = v + bias[c];
            }
        });
        out
    }

    fn bwd<T: Float + WithDType + Send + Sync>(&self, g: &Im2col, x: &[T], w: &[T], gy: &[T]) -> Vec<T> {
        let (ho, wo) = self.win.out(g.h, g.w);
        let (p, kdim) = (ho * wo, g.c * self.win.kh * self.win.kw);
        let (bp, co) = (g.b * p, self.co);
        // the gradient as (co, B P), the columns' layout
        let mut gp = vec![T::zero(); co * bp];
        gp.par_chunks_mut(bp).enumerate().for_each(|(c, o)| {
            for b in 0..g.b {
                o[b * p..(b + 1) * p].copy_from_slice(&gy[(b * co + c) * p..(b * co + c + 1) * p]);
            }
        });
        let db: Vec<T> = gp.par_chunks(bp).map(|r| r.iter().fold(T::zero(), |a, &v| a + v)).collect();
        let cols = g.gather(x);
        let mut dw = vec![T::zero(); co * kdim];
        // SAFETY: gp (co, bp); cols^T (bp, kdim) is cols (kdim, bp) with its strides swapped
        unsafe { gemm_into((co, kdim, bp), &mut dw, (&gp, bp as isize, 1), (&cols, 1, bp as isize)) };
        let mut dcols = cols;
        // SAFETY: w^T (kdim, co) is w (co, kdim) with its strides swapped; gp (co, bp)
        unsafe { gemm_into((kdim, bp, co), &mut dcols, (w, 1, kdim as isize), (&gp, bp as isize, 1)) };
        drop(gp);
        let mut out = g.scatter(&dcols);
        out.extend_from_slice(&dw);
        out.extend_from_slice(&db);
        out
    }
}

fn cpu<'a>(t: &'a Tensor) -> R<(std::sync::RwLockReadGuard<'a, candle_core::Storage>, &'a Layout)> {
    let (s, l) = t.storage_and_layout();
    if !matches!(&*s, candle_core::Storage::Cpu(_)) {
        return Err(candle_core::Error::Msg("conv backward: the gradient is not on the CPU".into()));
    }
    Ok((s, l))
}

impl CustomOp3 for Conv {
    fn name(&self) -> &'static str {
        "conv"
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
        let g = self.geometry(l1.shape())?;
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(x), CpuStorage::F32(w), CpuStorage::F32(b)) => {
                CpuStorage::F32(self.fwd(&g, slice(x, l1)?, slice(w, l2)?, slice(b, l3)?))
            }
            (CpuStorage::F64(x), CpuStorage::F64(w), CpuStorage::F64(b)) => {
                CpuStorage::F64(self.fwd(&g, slice(x, l1)?, slice(w, l2)?, slice(b, l3)?))
            }
            _ => return Err(candle_core::Error::Msg("conv: f32 or f64 of one dtype".into())),
        };
        Ok((out, self.out_shape(l1.shape())?))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> R<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (nx, nw) = (x.elem_count(), w.elem_count());
        let op = ConvGrad { conv: *self, grad: grad.contiguous()? };
        let packed = x.contiguous()?.apply_op3_no_bwd(&w.contiguous()?, &bias.contiguous()?, &op)?;
        Ok((
            Some(packed.narrow(0, 0, nx)?.reshape(x.shape())?),
            Some(packed.narrow(0, nx, nw)?.reshape(w.shape())?),
            Some(packed.narrow(0, nx + nw, self.co)?.reshape(bias.shape())?),
        ))
    }
}

impl CustomOp3 for ConvGrad {
    fn name(&self) -> &'static str {
        "conv-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        _s3: &CpuStorage,
        _l3: &Layout,
    ) -> R<(CpuStorage, Shape)> {
        let g = self.conv.geometry(l1.shape())?;
        let (gs, gl) = cpu(&self.grad)?;
        let out = match (s1, s2, &*gs) {
            (CpuStorage::F32(x), CpuStorage::F32(w), candle_core::Storage::Cpu(CpuStorage::F32(gy))) => {
                CpuStorage::F32(self.conv.bwd(&g, slice(x, l1)?, slice(w, l2)?, slice(gy, gl)?))
            }
            (CpuStorage::F64(x), CpuStorage::F64(w), candle_core::Storage::Cpu(CpuStorage::F64(gy))) => {
                CpuStorage::F64(self.conv.bwd(&g, slice(x, l1)?, slice(w, l2)?, slice(gy, gl)?))
            }
            _ => return Err(candle_core::Error::Msg("conv backward: f32 or f64 of one dtype".into())),
        };
        Ok((out, Shape::from(l1.shape().elem_count() + l2.shape().elem_count() + self.conv.co)))
    }
}

/// A convolution of x (B, Cin, T) or (B, Cin, H, W) with w (Cout, Cin, K) or (Cout, Cin, kh,
/// kw) over `win`, plus `bias` (Cout) where given, as one op (CPU; elsewhere, and with
/// [`super::fused::use_stock_ops`], the im2col op and a matmul).
pub fn conv(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, win: Window) -> R<Tensor> {
    let co = w.dims()[0];
    let rank_ok = matches!((x.rank(), w.rank()), (3, 3) | (4, 4));
    let cin_ok = x.dims().get(1) == w.dims().get(1);
    let taps_ok = if w.rank() == 3 { w.dims()[2] == win.kw && win.kh == 1 } else { w.dims()[2..] == [win.kh, win.kw] };
    if !(rank_ok && cin_ok && taps_ok) || bias.is_some_and(|b| b.elem_count() != co) {
        return Err(candle_core::Error::Msg(format!(
            "conv: input {:?}, weight {:?}, bias {:?} and window {win:?} do not fit",
            x.dims(),
            w.dims(),
            bias.map(|b| b.dims().to_vec())
        )));
    }
    let (h, wd) = if x.rank() == 3 { (1, x.dims()[2]) } else { (x.dims()[2], x.dims()[3]) };
    if h + 2 * win.pad_h < win.kh || wd + 2 * win.pad_w < win.kw {
        return Err(candle_core::Error::Msg(format!("conv: a {h} x {wd} input is smaller than the window")));
    }
    if !super::fused::fused_on(x.device()) {
        let y = if x.rank() == 3 { conv1d(x, w, win.pad_w, win.stride_w)? } else { conv2d_win(x, w, win)? };
        return match bias {
            Some(b) => {
                let mut s = vec![co];
                s.resize(y.rank() - 1, 1);
                y.broadcast_add(&b.reshape(s)?)
            }
            None => Ok(y),
        };
    }
    let zeros;
    let bias = match bias {
        Some(b) => b.contiguous()?,
        None => {
            zeros = Tensor::zeros(co, w.dtype(), w.device())?;
            zeros.clone()
        }
    };
    x.contiguous()?.apply_op3(&w.contiguous()?, &bias, Conv { win, co })
}

/// The columns of x (B, C, H, W) for `win`: (C kh kw, B Ho Wo).
pub fn im2col(x: &Tensor, win: Window) -> R<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    if h + 2 * win.pad_h < win.kh || w + 2 * win.pad_w < win.kw {
        return Err(candle_core::Error::Msg(format!("im2col: a {h} x {w} input is smaller than the window")));
    }
    x.contiguous()?.apply_op1(Im2col { win, b, c, h, w })
}

/// Conv1d of x (B, Cin, T) with w (Cout, Cin, K): im2col and one matmul.
pub fn conv1d(x: &Tensor, w: &Tensor, pad: usize, stride: usize) -> R<Tensor> {
    let (b, ci, t) = x.dims3()?;
    let (co, _, k) = w.dims3()?;
    let win = Window::one_d(k, stride, pad);
    let tout = win.out(1, t).1;
    let cols = im2col(&x.reshape((b, ci, 1, t))?, win)?;
    w.reshape((co, ci * k))?.matmul(&cols)?.reshape((co, b, tout))?.transpose(0, 1)?.contiguous()
}

/// Conv2d of x (B, Cin, H, W) with a square kernel w (Cout, Cin, k, k): im2col and one
/// matmul.
pub fn conv2d(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> R<Tensor> {
    let k = w.dims4()?.2;
    conv2d_win(x, w, Window::square(k, stride, pad))
}

fn conv2d_win(x: &Tensor, w: &Tensor, win: Window) -> R<Tensor> {
    let (b, ci, h, wd) = x.dims4()?;
    let (co, _, kh, kw) = w.dims4()?;
    let (ho, wo) = win.out(h, wd);
    let cols = im2col(x, win)?;
    w.reshape((co, ci * kh * kw))?.matmul(&cols)?.reshape((co, b, ho, wo))?.transpose(0, 1)?.contiguous()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use rand::{Rng, SeedableRng};

    fn rand_var(shape: &[usize], seed: u64, dtype: DType) -> Var {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n: usize = shape.iter().product();
        let v: Vec<f64> = (0..n).map(|_| r.random_range(-1.0..1.0)).collect();
        Var::from_tensor(&Tensor::from_vec(v, shape, &Device::Cpu).unwrap().to_dtype(dtype).unwrap()).unwrap()
    }

    fn values(t: &Tensor) -> Vec<f64> {
        t.flatten_all().unwrap().to_dtype(DType::F64).unwrap().to_vec1().unwrap()
    }

    /// The fused op's output and gradients (x, w, bias) against im2col + matmul + bias through
    /// candle's autograd, for 1-D and 2-D windows with strides and padding, in f64 and f32.
    #[test]
    fn fused_convolution_and_its_gradients_match_im2col_and_matmul() {
        let cases: [(&[usize], &[usize], Window); 4] = [
            (&[3, 4, 11], &[5, 4, 5], Window::one_d(5, 1, 2)),
            (&[2, 6, 10], &[3, 6, 3], Window::one_d(3, 2, 1)),
            (&[2, 3, 9], &[4, 3, 1], Window::one_d(1, 1, 0)),
            (&[2, 3, 9, 7], &[5, 3, 3, 3], Window::square(3, 2, 1)),
        ];
        for (i, (xs, ws, win)) in cases.into_iter().enumerate() {
            for dtype in [DType::F64, DType::F32] {
                let tol = if dtype == DType::F64 { 1e-10 } else { 1e-4 };
                let seed = 100 * i as u64;
                let (x, w, b) =
                    (rand_var(xs, seed, dtype), rand_var(ws, seed + 1, dtype), rand_var(&ws[..1], seed + 2, dtype));
                let fused = conv(x.as_tensor(), w.as_tensor(), Some(b.as_tensor()), win).unwrap();
                let plain = if xs.len() == 3 {
                    conv1d(x.as_tensor(), w.as_tensor(), win.pad_w, win.stride_w).unwrap()
                } else {
                    conv2d_win(x.as_tensor(), w.as_tensor(), win).unwrap()
                };
                let mut bs = vec![ws[0]];
                bs.resize(plain.rank() - 1, 1);
                let plain = plain.broadcast_add(&b.as_tensor().reshape(bs).unwrap()).unwrap();
                assert_eq!(fused.dims(), plain.dims(), "case {i}");
                let probe = rand_var(fused.dims(), seed + 3, dtype).as_tensor().detach();
                let grads = |y: &Tensor| (y * &probe).unwrap().sum_all().unwrap().backward().unwrap();
                let (gf, gp) = (grads(&fused), grads(&plain));
                let pairs = [(fused.clone(), plain.clone())].into_iter().chain(
                    [&x, &w, &b]
                        .map(|v| (gf.get(v.as_tensor()).unwrap().clone(), gp.get(v.as_tensor()).unwrap().clone())),
                );
                for (j, (a, e)) in pairs.enumerate() {
                    let (a, e) = (values(&a), values(&e));
                    for (k, (a, e)) in a.iter().zip(&e).enumerate() {
                        assert!(
                            (a - e).abs() <= tol * (1.0 + e.abs()),
                            "case {i} {dtype:?} tensor {j} element {k}: {a} against {e}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_convolution_refuses_shapes_that_do_not_fit() {
        let x = Tensor::zeros((2, 3, 8), DType::F32, &Device::Cpu).unwrap();
        let w = Tensor::zeros((4, 2, 3), DType::F32, &Device::Cpu).unwrap();
        let err = conv(&x, &w, None, Window::one_d(3, 1, 1)).unwrap_err().to_string();
        assert!(err.contains("do not fit"), "{err}");
        let w = Tensor::zeros((4, 3, 9), DType::F32, &Device::Cpu).unwrap();
        let err = conv(&x, &w, None, Window::one_d(9, 1, 0)).unwrap_err().to_string();
        assert!(err.contains("smaller than the window"), "{err}");
    }
}
