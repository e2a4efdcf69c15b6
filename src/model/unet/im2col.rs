//! im2col as one candle op with a hand-written backward (col2im), so that a convolution is
//! this op and one matmul. candle 0.9.2's CPU `conv1d` computes the kernel's gradient wrongly
//! for batches above one and `conv_transpose1d` has no backward; building im2col out of
//! narrowed views instead works but is slow to differentiate: every view's backward
//! allocates and adds a zero-padded copy of the whole input (a third of a training step went
//! to those adds). Here the forward is one gather and the backward one scatter-add.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor, WithDType};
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

    /// Calls `f(column row, output position, input index)` for every in-bounds tap of one
    /// channel; column rows are (ky, kx) in order, positions row-major.
    fn taps(&self, h: usize, w: usize, mut f: impl FnMut(usize, usize, usize)) {
        let (ho, wo) = self.out(h, w);
        for ky in 0..self.kh {
            for kx in 0..self.kw {
                let r = ky * self.kw + kx;
                for oy in 0..ho {
                    let iy = (oy * self.stride_h + ky) as isize - self.pad_h as isize;
                    if iy < 0 || iy >= h as isize {
                        continue;
                    }
                    for ox in 0..wo {
                        let ix = (ox * self.stride_w + kx) as isize - self.pad_w as isize;
                        if ix >= 0 && ix < w as isize {
                            f(r, oy * wo + ox, iy as usize * w + ix as usize);
                        }
                    }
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
                self.win.taps(self.h, self.w, |r, q, i| o[r * bp + b * p + q] = src[i]);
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
            self.win.taps(self.h, self.w, |r, q, i| o[i] += src[r * bp + b * p + q]);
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
    let (b, ci, h, wd) = x.dims4()?;
    let (co, _, k, _) = w.dims4()?;
    let win = Window::square(k, stride, pad);
    let (ho, wo) = win.out(h, wd);
    let cols = im2col(x, win)?;
    w.reshape((co, ci * k * k))?.matmul(&cols)?.reshape((co, b, ho, wo))?.transpose(0, 1)?.contiguous()
}
