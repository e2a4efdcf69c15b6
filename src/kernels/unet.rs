//! The ConditionalTemporalUnet on the GPU: weights uploaded once, the belief encoders and the
//! key/value projection of the belief tokens recorded in a per-plan graph, and every network
//! evaluation recorded once as a per-step graph that replays with one compute pass.

use std::collections::HashMap;

use super::nn::{
    download, gemm_groups, scratch, upload, GemmPath, Graph, Kernel, NnKernels, Slots, Winograd, Words, LOOP_BUDGET,
};
use super::winograd::Tile;
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::planner::diffusion::{UnetConfig, Weights};

/// An activation (B, C, T) channels-first on the GPU.
#[derive(Clone)]
pub struct Act {
    pub buf: wgpu::Buffer,
    pub c: usize,
    pub t: usize,
}

/// Records layers into a graph; the layer methods are public so tests can check each one.
pub struct Builder<'a> {
    pub ctx: &'a GpuContext,
    pub kernels: &'a NnKernels,
    pub w: &'a HashMap<String, wgpu::Buffer>,
    pub config: &'a UnetConfig,
    pub graph: Graph,
    pub batch: usize,
    /// im2col scratch of the direct GEMM path, shared by the ops (grown on demand).
    col: Option<(wgpu::Buffer, usize)>,
    /// Bytes of the scratch buffers (activations, im2col) allocated through [`Builder::scratch`].
    scratch_bytes: std::cell::Cell<u64>,
    /// Bytes of every activation asked for, reused or not (see [`Builder::release`]), and
    /// of the activation buffers actually made.
    act_bytes: std::cell::Cell<u64>,
    act_buffer_bytes: std::cell::Cell<u64>,
    /// Activation buffers no later op reads, for [`Builder::act`] to reuse.
    free: std::cell::RefCell<Vec<wgpu::Buffer>>,
}

/// The im2col mode word of a Conv1d whose B operand nn_im2col_conv gathers (nn_im2col's
/// mode 0 words; K <= 5, stride 1 or 2, not transposed).
const CONV_QUADS: u32 = 4;

/// Where the block epilogues of one ResidualTemporalBlock find their conditioning in the
/// `cond` buffer: batch row b at b `row_stride` (0: one row for the whole batch), the block's
/// values from its offset in the row.
#[derive(Clone)]
pub struct Cond {
    pub buf: wgpu::Buffer,
    pub row_stride: usize,
    pub offsets: HashMap<String, usize>,
}

impl<'a> Builder<'a> {
    pub fn new(
        ctx: &'a GpuContext,
        kernels: &'a NnKernels,
        w: &'a HashMap<String, wgpu::Buffer>,
        config: &'a UnetConfig,
        batch: usize,
    ) -> Self {
        Builder {
            ctx,
            kernels,
            w,
            config,
            graph: Graph::new(ctx),
            batch,
            col: None,
            scratch_bytes: Default::default(),
            act_bytes: Default::default(),
            act_buffer_bytes: Default::default(),
            free: Default::default(),
        }
    }

    /// A scratch buffer of `n` f32, counted in [`Builder::scratch_bytes`].
    pub fn scratch(&self, label: &str, n: usize) -> wgpu::Buffer {
        self.scratch_bytes.set(self.scratch_bytes.get() + (n * 4) as u64);
        scratch(self.ctx, label, n)
    }

    /// Bytes of every scratch buffer this builder has allocated. The graph's bind groups
    /// keep each one alive, including an im2col buffer that was later outgrown.
    pub fn scratch_bytes(&self) -> u64 {
        self.scratch_bytes.get()
    }

    /// Bytes of all the activations the layers asked for, as if none were reused, and of
    /// the buffers that hold them.
    pub fn act_bytes(&self) -> (u64, u64) {
        (self.act_bytes.get(), self.act_buffer_bytes.get())
    }

    /// A buffer of at least `n` f32 for an op's output: the smallest released one that is
    /// large enough, else a new one. (The ops of a graph run in the order they were recorded,
    /// so a buffer that no later op reads may be written again.)
    fn take(&self, label: &str, n: usize) -> wgpu::Buffer {
        let bytes = (n * 4) as u64;
        self.act_bytes.set(self.act_bytes.get() + bytes);
        let mut free = self.free.borrow_mut();
        let best = free.iter().enumerate().filter(|(_, b)| b.size() >= bytes).min_by_key(|(_, b)| b.size());
        match best.map(|(i, _)| i) {
            Some(i) => free.swap_remove(i),
            None => {
                self.act_buffer_bytes.set(self.act_buffer_bytes.get() + bytes);
                self.scratch(label, n)
            }
        }
    }

    /// Hands `a`'s buffer back for reuse: no op recorded after this may read it. The layer
    /// methods release only the temporaries they made, never their inputs or outputs.
    pub fn release(&self, a: Act) {
        let mut free = self.free.borrow_mut();
        debug_assert!(!free.contains(&a.buf), "an activation released twice");
        free.push(a.buf);
    }

    fn col(&mut self, n: usize) -> wgpu::Buffer {
        match &self.col {
            Some((b, len)) if *len >= n => b.clone(),
            _ => {
                let b = self.scratch("im2col", n);
                self.col = Some((b.clone(), n));
                b
            }
        }
    }

    /// Direct path: gathers the B operand with nn_im2col (`gather`: mode in word 0, its words
    /// from 4 on), then nn_gemm with A = the transposed weight `a` (see [`transpose_a`]),
    /// writing dst[y_off + (n / t) ys[0] + (n % t) ys[1] + m ys[2]].
    #[allow(clippy::too_many_arguments)]
    pub fn direct_with(
        &mut self,
        label: &str,
        gather: Words,
        src: &wgpu::Buffer,
        src2: Option<&wgpu::Buffer>,
        a: &wgpu::Buffer,
        m: usize,
        n: usize,
        kd: usize,
        t: usize,
        ys: [usize; 3],
        y_off: usize,
        flags: usize,
        bias: Option<&wgpu::Buffer>,
        res: Option<&wgpu::Buffer>,
        dst: &wgpu::Buffer,
    ) {
        let n4 = n.div_ceil(4) * 4;
        let col = self.col(kd * n.div_ceil(PANEL) * PANEL);
        let gw = gather.u(1, n4).u(2, kd).u(3, n);
        let slots = Slots { src: Some(src), src2, ..Default::default() };
        // mode CONV_QUADS: nn_im2col_conv, four columns an invocation; the other modes
        // nn_im2col, one column an invocation
        if gather.0[0] == CONV_QUADS {
            let groups = [Kernel::Im2colConv.groups(n4 / 4), 1, 1];
            self.graph.push(self.ctx, self.kernels, Kernel::Im2colConv, label, gw, slots, &col, groups);
        } else {
            let groups = [Kernel::Im2col.groups(n), 1, 1];
            self.graph.push(self.ctx, self.kernels, Kernel::Im2col, label, gw, slots, &col, groups);
        }
        let slots = Slots { src: Some(&col), wt: Some(a), bias, res, ..Default::default() };
        self.gemm(label, slots, m, n, kd, t, ys, y_off, flags, (1, [0; 3]), dst);
    }

    /// nn_gemm (nn_gemm_sg) of A^T `slots.wt` and B `slots.src`, both in panels, writing
    /// dst[y_off + (n / t) ys[0] + (n % t) ys[1] + m ys[2]] (epilogue `flags`, bias and res from
    /// `slots`); `batch` = (count, strides of A, B (vec4s) and dst): that many GEMMs, GEMM z
    /// reading and writing its operands z strides on.
    #[allow(clippy::too_many_arguments)]
    fn gemm(
        &mut self,
        label: &str,
        slots: Slots,
        m: usize,
        n: usize,
        kd: usize,
        t: usize,
        ys: [usize; 3],
        y_off: usize,
        flags: usize,
        batch: (usize, [usize; 3]),
        dst: &wgpu::Buffer,
    ) {
        let n4 = n.div_ceil(4) * 4;
        let m4 = m.div_ceil(4) * 4;
        let (count, zs) = batch;
        let words = Words::default()
            .u(0, m)
            .u(1, n)
            .u(2, kd)
            .u(3, m4 / 4)
            .u(4, n4 / 4)
            .u(5, t)
            .u(6, ys[0])
            .u(7, ys[1])
            .u(8, ys[2])
            .u(9, y_off)
            .u(10, flags | (slots.bias.is_some() as usize) | (slots.res.is_some() as usize) << 3)
            .u(11, zs[0])
            .u(12, zs[1])
            .u(13, zs[2]);
        use crate::gpu::shaders::consts::{nn_gemm, nn_gemm_sg};
        // GRID x GRID invocations a workgroup, each 4 columns and ROWS rows of C
        let (kernel, rows_per, grid) = if self.kernels.subgroups {
            (Kernel::GemmSg, nn_gemm_sg::ROWS, nn_gemm_sg::GRID)
        } else {
            (Kernel::Gemm, nn_gemm::ROWS, nn_gemm::GRID)
        };
        let (rows_per, grid) = (rows_per as usize, grid as usize);
        let groups = [(n4 / 4).div_ceil(grid) as u32, m4.div_ceil(rows_per).div_ceil(grid) as u32, count as u32];
        self.graph.push(self.ctx, self.kernels, kernel, label, words, slots, dst, groups);
    }

    /// The block convolution (Conv1d K 5, stride 1, pad 2) of concat(x, x2) by Winograd
    /// F(m, 5) with `tile` (src/kernels/winograd.rs): nn_wino_in / nn_wino3_in transforms the
    /// input tiles into the B operands of the points, one GEMM batched over them multiplies
    /// each by its transformed filter `{weight}#wino4` / `#wino3` (uploaded by
    /// [`upload_weights`]), and nn_wino_out / nn_wino3_out folds the products into the outputs of
    /// each tile, adding the bias and res.
    #[allow(clippy::too_many_arguments)]
    fn conv1d_winograd(
        &mut self,
        tile: Tile,
        p: &str,
        x: &Act,
        x2: Option<&Act>,
        cout: usize,
        bias: Option<&'a wgpu::Buffer>,
        res: Option<&Act>,
        out: &Act,
    ) {
        let np = tile.points();
        let cin = x.c + x2.map_or(0, |a| a.c);
        let (v, b_stride) = self.winograd_input(tile, p, x, x2);
        let (ncols, quads) = self.winograd_columns(tile, x.t);
        let prod = self.take("winograd products", np * cout * 4 * quads);
        let a = self.wb(&format!("{p}.weight{}", tile.suffix()));
        let strides = [cin * cout.div_ceil(PANEL) * PANEL / 4, b_stride, 4 * quads];
        let slots = Slots { src: Some(&v), wt: Some(a), ..Default::default() };
        self.gemm(p, slots, cout, ncols, cin, ncols, [0, 1, np * 4 * quads], 0, 0, (np, strides), &prod);
        self.winograd_output(tile, p, &prod, cout, x.t, bias, res, out);
        self.free.borrow_mut().push(prod);
    }

    /// Tile columns (batch x tiles of T) of a Winograd convolution, and their quads.
    pub fn winograd_columns(&self, tile: Tile, t: usize) -> (usize, usize) {
        let ncols = self.batch * tile.tiles(t);
        (ncols, ncols.div_ceil(4))
    }

    /// nn_wino_in / nn_wino3_in: the B operands of the points of concat(x, x2), each a panel
    /// matrix of Cin rows and the tile columns padded to a panel (see [`panel_at`]), one after
    /// another, in the shared im2col scratch; returns it and the vec4s per point's matrix.
    pub fn winograd_input(&mut self, tile: Tile, p: &str, x: &Act, x2: Option<&Act>) -> (wgpu::Buffer, usize) {
        let c2 = x2.map_or(0, |a| a.c);
        let cin = x.c + c2;
        let (ncols, quads) = self.winograd_columns(tile, x.t);
        let npad = ncols.div_ceil(PANEL) * PANEL;
        let v = self.col(tile.points() * cin * npad);
        let stride = cin * npad / 4;
        let words = Words::default()
            .u(1, ncols)
            .u(2, cin)
            .u(3, stride)
            .u(4, x.c)
            .u(5, c2)
            .u(6, x.t)
            .u(7, tile.tiles(x.t))
            .u(8, quads);
        let slots = Slots { src: Some(&x.buf), src2: x2.map(|a| &a.buf), ..Default::default() };
        let kernel = if tile == Tile::F4 { Kernel::WinoIn } else { Kernel::WinoIn3 };
        self.graph.push(self.ctx, self.kernels, kernel, p, words, slots, &v, kernel.grid(quads * cin));
        (v, stride)
    }

    /// nn_wino_out / nn_wino3_out: `out` (Cout, T) from the products prod[(o points + p) 4
    /// quads + n] of tile column n (+ bias, + res).
    #[allow(clippy::too_many_arguments)]
    pub fn winograd_output(
        &mut self,
        tile: Tile,
        p: &str,
        prod: &wgpu::Buffer,
        cout: usize,
        t: usize,
        bias: Option<&wgpu::Buffer>,
        res: Option<&Act>,
        out: &Act,
    ) {
        let (ncols, quads) = self.winograd_columns(tile, t);
        let words = Words::default()
            .u(0, cout)
            .u(1, ncols)
            .u(2, tile.tiles(t))
            .u(3, t)
            .u(4, bias.is_some() as usize | (res.is_some() as usize) << 3)
            .u(5, quads);
        let slots = Slots { src: Some(prod), bias, res: res.map(|r| &r.buf), ..Default::default() };
        let kernel = if tile == Tile::F4 { Kernel::WinoOut } else { Kernel::WinoOut3 };
        self.graph.push(self.ctx, self.kernels, kernel, p, words, slots, &out.buf, kernel.grid(cout * quads));
    }

    fn wb(&self, name: &str) -> &'a wgpu::Buffer {
        let w: &'a HashMap<String, wgpu::Buffer> = self.w;
        w.get(name).unwrap_or_else(|| panic!("no GPU tensor {name} (weights are checked at load)"))
    }

    fn act(&self, label: &str, c: usize, t: usize) -> Act {
        Act { buf: self.take(label, self.batch * c * t), c, t }
    }

    /// Conv1d (`transposed`: ConvTranspose1d) of concat(x, x2) with weights `p.weight`
    /// (+ `p.bias`), optionally + res.
    #[allow(clippy::too_many_arguments)]
    pub fn conv1d(
        &mut self,
        p: &str,
        x: &Act,
        x2: Option<&Act>,
        cout: usize,
        k: usize,
        stride: usize,
        pad: usize,
        bias: bool,
        transposed: bool,
        res: Option<&Act>,
    ) -> Act {
        let c2 = x2.map_or(0, |a| a.c);
        let tout = if transposed { (x.t - 1) * stride + k - 2 * pad } else { (x.t + 2 * pad - k) / stride + 1 };
        let out = self.act(p, cout, tout);
        let flags = bias as usize | (res.is_some() as usize) << 1 | (transposed as usize) << 2;
        let words = Words::default()
            .u(0, self.batch)
            .u(1, x.c)
            .u(2, c2)
            .u(3, cout)
            .u(4, x.t)
            .u(5, tout)
            .u(6, k)
            .u(7, stride)
            .u(8, pad)
            .u(9, flags);
        let wname = format!("{p}.weight");
        let bname = format!("{p}.bias");
        if self.kernels.gemm == GemmPath::Direct && transposed && (k, stride, pad) == (4, 2, 1) {
            // by output parity (UPSAMPLE_PHASES): two 2-tap convolutions of the input, each
            // writing every other output
            let b = if bias { Some(self.wb(&bname)) } else { None };
            let (kd, n, ys) = ((x.c + c2) * 2, self.batch * x.t, [cout * tout, 2, tout]);
            let res = res.map(|a| &a.buf);
            for ((phase, pad_p), _) in UPSAMPLE_PHASES {
                let g = Words::default()
                    .u(0, CONV_QUADS as usize)
                    .u(4, x.c)
                    .u(5, c2)
                    .u(6, x.t)
                    .u(7, x.t)
                    .u(8, 2)
                    .u(9, 1)
                    .u(10, pad_p);
                let a = self.wb(&format!("{wname}#{phase}"));
                self.direct_with(p, g, &x.buf, x2.map(|a| &a.buf), a, cout, n, kd, x.t, ys, phase, 0, b, res, &out.buf);
            }
            return out;
        }
        let block = self.kernels.gemm == GemmPath::Direct && !transposed && (k, stride, pad) == (5, 1, 2);
        if let Some(tile) = self.kernels.winograd.tile(self.batch, x.t).filter(|_| block) {
            // the block convolutions, by Winograd
            let b = if bias { Some(self.wb(&bname)) } else { None };
            self.conv1d_winograd(tile, p, x, x2, cout, b, res, &out);
            return out;
        }
        if self.kernels.gemm == GemmPath::Direct {
            // nn_im2col_conv takes K <= 5 at stride 1 or 2, nn_im2col (mode 0) the others
            let quads = !transposed && k <= 5 && (1..=2).contains(&stride);
            let g = Words::default()
                .u(0, if quads { CONV_QUADS as usize } else { 0 })
                .u(4, x.c)
                .u(5, c2)
                .u(6, x.t)
                .u(7, tout)
                .u(8, k)
                .u(9, stride)
                .u(10, pad)
                .u(11, transposed as usize);
            let b = if bias { Some(self.wb(&bname)) } else { None };
            let kd = (x.c + c2) * k;
            let n = self.batch * tout;
            let a = self.wb(&wname);
            self.direct_with(
                p,
                g,
                &x.buf,
                x2.map(|a| &a.buf),
                a,
                cout,
                n,
                kd,
                tout,
                [cout * tout, 1, tout],
                0,
                0,
                b,
                res.map(|a| &a.buf),
                &out.buf,
            );
            return out;
        }
        let slots = Slots {
            src: Some(&x.buf),
            src2: x2.map(|a| &a.buf),
            wt: Some(self.wb(&wname)),
            bias: if bias { Some(self.wb(&bname)) } else { None },
            res: res.map(|a| &a.buf),
            extra: None,
        };
        self.graph.push(
            self.ctx,
            self.kernels,
            Kernel::Conv1d,
            p,
            words,
            slots,
            &out.buf,
            gemm_groups(cout, self.batch * tout),
        );
        out
    }

    /// GroupNorm with affine `p`, Mish, then + time bias / FiLM from `cond` at `rtb`, + res.
    pub fn group_norm(&mut self, p: &str, x: &Act, mish: bool, cond: Option<(&Cond, &str)>, res: Option<&Act>) -> Act {
        let out = self.act(p, x.c, x.t);
        let mut words = Words::default().u(0, self.batch).u(1, x.c).u(2, x.t).u(3, self.config.groups).f(4, 1e-5);
        let mut flags = mish as usize | (res.is_some() as usize) << 3;
        if let Some((c, rtb)) = cond {
            let off = c.offsets[rtb];
            flags |= 2 | 4;
            words = words.u(6, off).u(7, c.row_stride).u(8, off + x.c).u(9, c.row_stride);
        }
        let words = words.u(5, flags);
        let slots = Slots {
            src: Some(&x.buf),
            src2: cond.map(|c| &c.0.buf),
            wt: Some(self.wb(&format!("{p}.weight"))),
            bias: Some(self.wb(&format!("{p}.bias"))),
            res: res.map(|a| &a.buf),
            extra: cond.map(|c| &c.0.buf),
        };
        // CPU adapters: the barrier-free kernel, where its loops stay under llvmpipe's cap
        let n = x.c / self.config.groups * x.t;
        if self.kernels.gemm == GemmPath::Direct && 3 * n + x.c < LOOP_BUDGET {
            let grid = [Kernel::GroupNormRows.groups(self.batch * self.config.groups), 1, 1];
            self.graph.push(self.ctx, self.kernels, Kernel::GroupNormRows, p, words, slots, &out.buf, grid);
        } else {
            let groups = [self.config.groups as u32, self.batch as u32, 1];
            self.graph.push(self.ctx, self.kernels, Kernel::GroupNorm, p, words, slots, &out.buf, groups);
        }
        out
    }

    /// Conv1dBlock: conv k (pad k/2) -> GroupNorm -> Mish (+ epilogues).
    pub fn conv_block(
        &mut self,
        p: &str,
        x: &Act,
        x2: Option<&Act>,
        cout: usize,
        cond: Option<(&Cond, &str)>,
        res: Option<&Act>,
    ) -> Act {
        let h = self.conv1d(&format!("{p}.block.0"), x, x2, cout, 5, 1, 2, true, false, None);
        let out = self.group_norm(&format!("{p}.block.2"), &h, true, cond, res);
        self.release(h);
        out
    }

    /// ResidualTemporalBlock `p` on concat(x, x2).
    pub fn rtb(&mut self, p: &str, x: &Act, x2: Option<&Act>, cout: usize, cond: &Cond) -> Act {
        let h = self.conv_block(&format!("{p}.block1"), x, x2, cout, Some((cond, p)), None);
        let cin = x.c + x2.map_or(0, |a| a.c);
        let res = if cin != cout {
            Some(self.conv1d(&format!("{p}.residual"), x, x2, cout, 1, 1, 0, true, false, None))
        } else {
            None
        };
        let out = self.conv_block(&format!("{p}.block2"), &h, None, cout, None, Some(res.as_ref().unwrap_or(x)));
        self.release(h);
        if let Some(r) = res {
            self.release(r);
        }
        out
    }

    /// LayerNorm over the last dimension of a row-major (rows, d) matrix with `p.weight`,
    /// `p.bias` (nn_layernorm with T = 1).
    pub fn layer_norm_rows(&mut self, p: &str, x: &wgpu::Buffer, rows: usize, d: usize, eps: f64) -> wgpu::Buffer {
        let out = self.scratch(p, rows * d);
        self.layer_norm_rows_into(p, x, rows, d, eps, &out);
        out
    }

    /// LayerNorm over the last dimension of (rows, d) with `p.weight`, `p.bias`, into `out`.
    pub fn layer_norm_rows_into(
        &mut self,
        p: &str,
        x: &wgpu::Buffer,
        rows: usize,
        d: usize,
        eps: f64,
        out: &wgpu::Buffer,
    ) {
        let words = Words::default().u(0, rows).u(1, d).u(2, 1).f(3, eps);
        let slots = Slots {
            src: Some(x),
            wt: Some(self.wb(&format!("{p}.weight"))),
            bias: Some(self.wb(&format!("{p}.bias"))),
            ..Default::default()
        };
        self.graph.push(
            self.ctx,
            self.kernels,
            Kernel::LayerNorm,
            p,
            words,
            slots,
            out,
            [Kernel::LayerNorm.groups(rows), 1, 1],
        );
    }

    /// LayerNorm over channels with `p.g`, `p.b`.
    pub fn layer_norm(&mut self, p: &str, x: &Act) -> Act {
        let out = self.act(p, x.c, x.t);
        let words = Words::default().u(0, self.batch).u(1, x.c).u(2, x.t).f(3, 1e-5);
        let slots = Slots {
            src: Some(&x.buf),
            wt: Some(self.wb(&format!("{p}.g"))),
            bias: Some(self.wb(&format!("{p}.b"))),
            ..Default::default()
        };
        let n = self.batch * x.t;
        self.graph.push(
            self.ctx,
            self.kernels,
            Kernel::LayerNorm,
            p,
            words,
            slots,
            &out.buf,
            [Kernel::LayerNorm.groups(n), 1, 1],
        );
        out
    }

    /// LinearAttention `p` (to_qkv, core, to_out), + res when given.
    pub fn linear_attention(&mut self, p: &str, x: &Act, res: Option<&Act>) -> Act {
        let (heads, dh) = (self.config.attn_heads, self.config.attn_dim_head);
        let hidden = heads * dh;
        let qkv = self.conv1d(&format!("{p}.to_qkv"), x, None, 3 * hidden, 1, 1, 0, false, false, None);
        let core = self.act(&format!("{p}.core"), hidden, x.t);
        let words = Words::default().u(0, self.batch).u(1, heads).u(2, dh).u(3, x.t).f(4, (dh as f64).powf(-0.5));
        let slots = Slots { src: Some(&qkv.buf), ..Default::default() };
        // nn_linattn_sg takes heads of 32 (the authors'), on 8-lane subgroups
        let kernel = if self.kernels.subgroups && dh == 32 { Kernel::LinAttnSg } else { Kernel::LinAttn };
        self.graph.push(
            self.ctx,
            self.kernels,
            kernel,
            p,
            words,
            slots,
            &core.buf,
            [heads as u32, self.batch as u32, 1],
        );
        self.release(qkv);
        let out = self.conv1d(&format!("{p}.to_out"), &core, None, x.c, 1, 1, 0, true, false, res);
        self.release(core);
        out
    }

    /// Residual(PreNorm(LinearAttention)) named `p`.
    pub fn attn_block(&mut self, p: &str, x: &Act) -> Act {
        let n = self.layer_norm(&format!("{p}.fn.norm"), x);
        let out = self.linear_attention(&format!("{p}.fn.fn"), &n, Some(x));
        self.release(n);
        out
    }

    /// Linear layer over `rows` rows with explicit strides (see nn_linear.wgsl).
    #[allow(clippy::too_many_arguments)]
    pub fn linear(
        &mut self,
        p: &str,
        x: &wgpu::Buffer,
        rows: usize,
        t: usize,
        xs: [usize; 3],
        i: usize,
        o: usize,
        y: &wgpu::Buffer,
        ys: [usize; 3],
        y_off: usize,
        flags: usize,
        res: Option<&wgpu::Buffer>,
    ) {
        if self.kernels.gemm == GemmPath::Direct {
            let g =
                Words::default().u(0, 1).u(4, t).u(5, xs[0]).u(6, xs[1]).u(7, xs[2]).u(8, (flags & 2 != 0) as usize);
            let b = if flags & 1 != 0 { Some(self.wb(&format!("{p}.bias"))) } else { None };
            let a = self.wb(&format!("{p}.weight"));
            self.direct_with(p, g, x, None, a, o, rows, i, t, ys, y_off, flags & (4 | 16 | 32), b, res, y);
            return;
        }
        let words = Words::default()
            .u(0, rows)
            .u(1, i)
            .u(2, o)
            .u(3, t)
            .u(4, xs[0])
            .u(5, xs[1])
            .u(6, xs[2])
            .u(7, ys[0])
            .u(8, ys[1])
            .u(9, ys[2])
            .u(10, flags | (res.is_some() as usize) << 3)
            .u(11, y_off);
        let slots = Slots {
            src: Some(x),
            wt: Some(self.wb(&format!("{p}.weight"))),
            bias: if flags & 1 != 0 { Some(self.wb(&format!("{p}.bias"))) } else { None },
            res,
            ..Default::default()
        };
        self.graph.push(self.ctx, self.kernels, Kernel::Linear, p, words, slots, y, gemm_groups(o, rows));
    }

    /// Stride-2 3x3 Conv2d + Mish on (batch 1, C, H, W).
    pub fn conv2d_mish(
        &mut self,
        p: &str,
        x: &wgpu::Buffer,
        cin: usize,
        h: usize,
        w: usize,
        cout: usize,
    ) -> (wgpu::Buffer, usize, usize) {
        let (ho, wo) = ((h - 1) / 2 + 1, (w - 1) / 2 + 1);
        let out = self.scratch(p, cout * ho * wo);
        if self.kernels.gemm == GemmPath::Direct {
            let n = ho * wo;
            let g = Words::default().u(0, 2).u(4, h).u(5, w).u(6, wo);
            let b = Some(self.wb(&format!("{p}.bias")));
            self.direct_with(
                p,
                g,
                x,
                None,
                self.wb(&format!("{p}.weight")),
                cout,
                n,
                cin * 9,
                n,
                [0, 1, n],
                0,
                4,
                b,
                None,
                &out,
            );
            return (out, ho, wo);
        }
        let words = Words::default().u(0, 1).u(1, cin).u(2, h).u(3, w).u(4, cout).u(5, ho).u(6, wo);
        let slots = Slots {
            src: Some(x),
            wt: Some(self.wb(&format!("{p}.weight"))),
            bias: Some(self.wb(&format!("{p}.bias"))),
            ..Default::default()
        };
        self.graph.push(
            self.ctx,
            self.kernels,
            Kernel::Conv2d,
            p,
            words,
            slots,
            &out,
            [Kernel::Conv2d.groups(ho * wo), cout as u32, 1],
        );
        (out, ho, wo)
    }

    /// Adaptive average pool of (1, C, H, W) to g x g; `tokens`: (g g, C) row-major.
    pub fn pool(
        &mut self,
        label: &str,
        x: &wgpu::Buffer,
        c: usize,
        h: usize,
        w: usize,
        g: usize,
        tokens: bool,
    ) -> wgpu::Buffer {
        let out = self.scratch(label, c * g * g);
        let words = Words::default().u(0, 1).u(1, c).u(2, h).u(3, w).u(4, g).u(5, tokens as usize);
        let slots = Slots { src: Some(x), ..Default::default() };
        self.graph.push(
            self.ctx,
            self.kernels,
            Kernel::Pool,
            label,
            words,
            slots,
            &out,
            [Kernel::Pool.groups(g * g), c as u32, 1],
        );
        out
    }

    /// Whether [`Self::attention_rows`] takes `a` (the direct GEMM path, a head of at most 64
    /// in whole vec4s, and keys within the loop budget).
    pub fn attention_rows_fit(&self, a: &AttnRows) -> bool {
        let fits = a.dh % 4 == 0 && a.dh <= 64 && a.keys * (3 * a.dh / 4 + 2) + a.dh < LOOP_BUDGET;
        self.kernels.gemm == GemmPath::Direct && fits && a.seq > 0
    }

    /// Records the barrier-free attention kernel (nn_attn_rows) for `a`, q rows in `q` and keys
    /// and values in `kv`, and returns true, where it is the right kernel: on the direct path
    /// (CPU adapters), and where its loops stay under llvmpipe's 65535 iterations per
    /// invocation. Otherwise records nothing and returns false.
    pub fn attention_rows(
        &mut self,
        label: &str,
        a: &AttnRows,
        q: &wgpu::Buffer,
        kv: &wgpu::Buffer,
        out: &wgpu::Buffer,
    ) -> bool {
        if !self.attention_rows_fit(a) {
            return false;
        }
        let words = Words::default()
            .u(0, a.rows)
            .u(1, a.keys)
            .u(2, a.heads)
            .u(3, a.dh)
            .f(4, (a.dh as f64).powf(-0.5))
            .u(5, a.q_stride)
            .u(6, a.kv_stride)
            .u(7, a.k_off)
            .u(8, a.v_off)
            .u(9, a.seq)
            .u(10, a.kv_per_batch)
            .u(11, a.causal as usize);
        let slots = Slots { src: Some(q), src2: Some(kv), ..Default::default() };
        // R rows of one batch element and head an invocation (common/attn_rows.wgsl); the
        // subgroup variant pads each batch element and head to whole 8-lane subgroups
        let groups = a.seq.div_ceil(crate::gpu::shaders::consts::attn_rows::R as usize);
        let (kernel, groups) = if self.kernels.subgroups {
            (Kernel::AttnRowsSg, groups.next_multiple_of(8))
        } else {
            (Kernel::AttnRows, groups)
        };
        let invocations = a.rows.div_ceil(a.seq) * groups * a.heads;
        let grid = [kernel.groups(invocations), 1, 1];
        self.graph.push(self.ctx, self.kernels, kernel, label, words, slots, out, grid);
        true
    }

    /// Cross-attention of x (B, mid, T) over kv (N, 2 inner); returns x + attention.
    pub fn cross_attention(&mut self, x: &Act, kv: &wgpu::Buffer, n_tok: usize) -> Act {
        let (heads, dh) = (self.config.cross_heads, self.config.cross_dim_head);
        let inner = heads * dh;
        let (c, t, b) = (x.c, x.t, self.batch);
        let q = self.act("xattn q", t * inner, 1);
        self.linear(
            "mid_cross_attn.to_q",
            &x.buf,
            b * t,
            t,
            [c * t, 1, t],
            c,
            inner,
            &q.buf,
            [t * inner, inner, 1],
            0,
            0,
            None,
        );
        let o = self.act("xattn o", t * inner, 1);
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
        if !self.attention_rows("mid_cross_attn", &rows, &q.buf, kv, &o.buf) {
            // GPUs: the workgroup-per-row kernel
            let words = Words::default().u(0, b * t).u(1, n_tok).u(2, heads).u(3, dh).f(4, (dh as f64).powf(-0.5));
            let slots = Slots { src: Some(&q.buf), src2: Some(kv), ..Default::default() };
            let grid = [(b * t) as u32, heads as u32, 1];
            self.graph.push(self.ctx, self.kernels, Kernel::CrossAttn, "mid_cross_attn", words, slots, &o.buf, grid);
        }
        self.release(q);
        let out = self.act("xattn out", c, t);
        self.linear(
            "mid_cross_attn.to_out",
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
        self.release(o);
        out
    }
}

/// Shape of one nn_attn_rows dispatch (see shaders/nn_attn_rows.wgsl): `rows` query rows of
/// `heads` x `dh`, row strides and the key / value offsets within a kv row, `seq` rows per
/// batch element, `kv_per_batch` kv rows per batch element (0: all share the same `keys`).
pub struct AttnRows {
    pub rows: usize,
    pub keys: usize,
    pub heads: usize,
    pub dh: usize,
    pub q_stride: usize,
    pub kv_stride: usize,
    pub k_off: usize,
    pub v_off: usize,
    pub seq: usize,
    pub kv_per_batch: usize,
    pub causal: bool,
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
                if !transposed && t.shape.len() == 3 && t.shape[2] == super::winograd::R {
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

/// A operand of nn_gemm: A^T (Kd x M) in the 32-column panels of gemm_direct.wgsl (M padded
/// with zeros to a multiple of 32; see [`panel_at`]), A[m][kk] = W[m][kk] (Conv1d
/// (Cout, Cin, K), Linear (O, I), Conv2d (Cout, Cin, 3, 3)), or for a ConvTranspose1d weight
/// (Cin, Cout, K): A[m][ci K + j] = W[ci][m][j].
pub fn transpose_a(w: &[f32], shape: &[usize], conv_transposed: bool) -> Vec<f32> {
    let (m, kd) = if conv_transposed { (shape[1], shape[0] * shape[2]) } else { (shape[0], w.len() / shape[0]) };
    let mut out = vec![0f32; kd * m.div_ceil(PANEL) * PANEL];
    for mi in 0..m {
        for kk in 0..kd {
            let v = if conv_transposed {
                let (ci, j) = (kk / shape[2], kk % shape[2]);
                w[(ci * shape[1] + mi) * shape[2] + j]
            } else {
                w[mi * kd + kk]
            };
            out[panel_at(mi, kk, kd)] = v;
        }
    }
    out
}

/// ConvTranspose1d with K = 4, stride 2 and pad 1 (Upsample1d) by output parity: output 2u + p
/// is a 2-tap convolution of the input, x[u + a - pad_p] with tap `taps[a]` of the kernel (even:
/// x[u - 1], x[u] with taps 3, 1; odd: x[u], x[u + 1] with taps 2, 0). Each phase's A^T is
/// uploaded as "{weight}#{phase}", so the direct path multiplies by the 2 taps that meet each
/// output instead of im2col's 4 rows of which 2 are zeros. (phase, pad_p), taps.
const UPSAMPLE_PHASES: [((usize, usize), [usize; 2]); 2] = [((0, 1), [3, 1]), ((1, 0), [2, 0])];

/// A^T (panels) of one phase of a ConvTranspose1d weight (Cin, Cout, K): row kk = ci 2 + a holds
/// w[ci, m, taps[a]].
fn phase_a(w: &[f32], shape: &[usize], taps: [usize; 2]) -> Vec<f32> {
    let (cin, m, k) = (shape[0], shape[1], shape[2]);
    let kd = 2 * cin;
    let mut out = vec![0f32; kd * m.div_ceil(PANEL) * PANEL];
    for mi in 0..m {
        for kk in 0..kd {
            out[panel_at(mi, kk, kd)] = w[((kk / 2) * m + mi) * k + taps[kk % 2]];
        }
    }
    out
}

/// A^T (panels, Cin x Cout each) of the transformed filters U_p of a Conv1d weight (Cout,
/// Cin, 5), one point after another: the A operands of the batched GEMM of
/// [`Builder::conv1d_winograd`].
fn winograd_a(tile: Tile, w: &[f32], shape: &[usize]) -> Vec<f32> {
    let (cout, cin) = (shape[0], shape[1]);
    let u = super::winograd::filter(tile, w, cout, cin);
    u.chunks(cout * cin).flat_map(|up| transpose_a(up, &[cout, cin], false)).collect()
}

/// Columns of one panel of the direct GEMM's operands (shaders/common/panel.wgsl counts them
/// in vec4s).
pub const PANEL: usize = 4 * crate::gpu::shaders::consts::panel::PANEL as usize;

/// Index of element (row kk, column j) of a Kd-row panel matrix (gemm_direct.wgsl): the
/// panels of 32 columns follow each other, each row-major.
pub fn panel_at(j: usize, kk: usize, kd: usize) -> usize {
    (j / PANEL) * kd * PANEL + kk * PANEL + j % PANEL
}

/// The network for a batch of `batch` samples of `horizon` poses over an H x W belief.
pub struct GpuUnet {
    pub config: UnetConfig,
    pub batch: usize,
    pub horizon: usize,
    pub height: usize,
    pub width: usize,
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
        let cfg = w.config.clone();
        if batch == 0 {
            return Err(Error::invalid("--k", "the batch needs at least one trajectory"));
        }
        let div = 1usize << cfg.n_down();
        if horizon == 0 || horizon % div != 0 {
            return Err(Error::invalid("--horizon", format!("{horizon} is not a positive multiple of {div}")));
        }
        if height < 2 || width < 2 {
            return Err(Error::invalid("belief", "the map must be at least 2 x 2"));
        }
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
        let forms = BlockForms::Network { batch, horizon, mode: kernels.winograd };
        let (wbufs, offsets, cond_rows) = upload_weights(ctx, w, kernels.gemm, forms)?;
        let td = cfg.time_dim;
        let bd = cfg.belief_dim;
        let (b, t) = (batch, horizon);
        // one conditioning row per diffusion step: the time embedding of the step and the
        // belief embedding, through time_mlp, context_proj and every block's time_mlp / FiLM
        let steps = cfg.n_timesteps;
        let belief = scratch(ctx, "belief", height * width);
        let ctxin = scratch(ctx, "ctxin", steps * (td + bd));
        let kv = scratch(ctx, "kv", tokens * 2 * cfg.cross_heads * cfg.cross_dim_head);

        // ---- per-plan encoders ----
        let mut eb = Builder::new(ctx, kernels, &wbufs, &cfg, 1);
        let (mut h, mut hh, mut ww, mut c) = (belief.clone(), height, width, 1);
        for (i, &co) in cfg.belief_channels.iter().enumerate() {
            let (o, a, bb) = eb.conv2d_mish(&format!("belief_encoder.net.{}", 2 * i), &h, c, hh, ww, co);
            (h, hh, ww, c) = (o, a, bb, co);
        }
        let pooled = eb.pool("belief pool", &h, c, hh, ww, 1, false);
        // the same embedding for every step's row (x row stride 0), into ctxin[:, td..]
        eb.linear("belief_encoder.net.8", &pooled, steps, 1, [0, 0, 1], c, bd, &ctxin, [td + bd, 0, 1], td, 1, None);
        let (mut h, mut hh, mut ww, mut c) = (belief.clone(), height, width, 1);
        let chans: Vec<usize> = cfg.token_channels.iter().copied().chain(std::iter::once(cfg.mid_dim())).collect();
        for (i, &co) in chans.iter().enumerate() {
            let (o, a, bb) = eb.conv2d_mish(&format!("belief_token_encoder.conv.{}", 2 * i), &h, c, hh, ww, co);
            (h, hh, ww, c) = (o, a, bb, co);
        }
        let g = cfg.token_grid;
        let toks = eb.pool("token pool", &h, c, hh, ww, g, true);
        let inner = cfg.cross_heads * cfg.cross_dim_head;
        eb.linear(
            "mid_cross_attn.to_kv",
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
            Words::default().u(0, steps).u(1, td).f(2, 0.0).f(3, 1.0),
            Slots::default(),
            &te,
            [Kernel::TimeEmb.groups(steps * td), 1, 1],
        );
        let h1 = scratch(ctx, "time hidden", steps * 4 * td);
        let s = steps;
        eb.linear("time_mlp.1", &te, s, 1, [td, 0, 1], td, 4 * td, &h1, [4 * td, 0, 1], 0, 1 | 4, None);
        eb.linear("time_mlp.3", &h1, s, 1, [4 * td, 0, 1], 4 * td, td, &ctxin, [td + bd, 0, 1], 0, 1, None);
        let emb2 = scratch(ctx, "emb, mish(emb)", steps * 2 * td);
        eb.linear("context_proj", &ctxin, s, 1, [td + bd, 0, 1], td + bd, td, &emb2, [2 * td, 0, 1], 0, 1, None);
        eb.linear("context_proj", &ctxin, s, 1, [td + bd, 0, 1], td + bd, td, &emb2, [2 * td, 0, 1], td, 1 | 4, None);
        let cond_table = scratch(ctx, "cond table", steps * cond_rows);
        eb.linear("cond", &emb2, s, 1, [2 * td, 0, 1], 2 * td, cond_rows, &cond_table, [cond_rows, 0, 1], 0, 1, None);
        let encode = eb.graph;

        // ---- per-step network ----
        let mut sb = Builder::new(ctx, kernels, &wbufs, &cfg, b);
        // the step's row of the table, copied in by `record`, serves every batch row
        let cond = Cond { buf: scratch(ctx, "cond", cond_rows), row_stride: 0, offsets };

        let x = Act { buf: scratch(ctx, "x", b * cfg.transition_dim * t), c: cfg.transition_dim, t };
        let dims = cfg.dims();
        let levels = dims.len() - 1;
        // each activation is released once the last op that reads it is recorded, so later
        // layers reuse its buffer; `kept` marks an h that must outlive its replacement (the
        // input x, and each skip until ups reads it)
        let mut h = x.clone();
        let mut kept = true;
        let advance = |sb: &Builder, h: &mut Act, kept: &mut bool, next: Act| {
            let old = std::mem::replace(h, next);
            if !std::mem::replace(kept, false) {
                sb.release(old);
            }
        };
        let mut skips = Vec::new();
        for l in 0..levels {
            let o = dims[l + 1];
            let n = sb.rtb(&format!("downs.{l}.0"), &h, None, o, &cond);
            advance(&sb, &mut h, &mut kept, n);
            let n = sb.rtb(&format!("downs.{l}.1"), &h, None, o, &cond);
            advance(&sb, &mut h, &mut kept, n);
            let n = sb.attn_block(&format!("downs.{l}.2"), &h);
            advance(&sb, &mut h, &mut kept, n);
            // the level-0 skip is never read: only levels 1.. are concatenated on the way up
            if l > 0 {
                skips.push(h.clone());
                kept = true;
            }
            if l + 1 < levels {
                let n = sb.conv1d(&format!("downs.{l}.3.conv"), &h, None, o, 3, 2, 1, true, false, None);
                advance(&sb, &mut h, &mut kept, n);
            }
        }
        let mid = cfg.mid_dim();
        let n = sb.rtb("mid1", &h, None, mid, &cond);
        advance(&sb, &mut h, &mut kept, n);
        let n = sb.cross_attention(&h, &kv, tokens);
        advance(&sb, &mut h, &mut kept, n);
        let n = sb.attn_block("mid_attn", &h);
        advance(&sb, &mut h, &mut kept, n);
        let n = sb.rtb("mid2", &h, None, mid, &cond);
        advance(&sb, &mut h, &mut kept, n);
        for (u, l) in (1..levels).rev().enumerate() {
            let i = dims[l];
            let skip = skips.pop().expect("one skip per level below the top");
            let n = sb.rtb(&format!("ups.{u}.0"), &h, Some(&skip), i, &cond);
            advance(&sb, &mut h, &mut kept, n);
            sb.release(skip);
            let n = sb.rtb(&format!("ups.{u}.1"), &h, None, i, &cond);
            advance(&sb, &mut h, &mut kept, n);
            let n = sb.attn_block(&format!("ups.{u}.2"), &h);
            advance(&sb, &mut h, &mut kept, n);
            let n = sb.conv1d(&format!("ups.{u}.3.conv"), &h, None, i, 4, 2, 1, true, true, None);
            advance(&sb, &mut h, &mut kept, n);
        }
        let n = sb.conv_block("final.0", &h, None, cfg.dim, None, None);
        advance(&sb, &mut h, &mut kept, n);
        let eps = sb.conv1d("final.1", &h, None, cfg.transition_dim, 1, 1, 0, true, false, None);
        sb.release(h);
        let (step_scratch_bytes, step_act_bytes) = (sb.scratch_bytes(), sb.act_bytes());
        tracing::debug!(step_scratch_bytes, ?step_act_bytes, "per-step buffers");
        ctx.check()?;
        Ok(GpuUnet {
            config: w.config.clone(),
            batch: b,
            horizon: t,
            height,
            width,
            encode,
            step: sb.graph,
            cond_table,
            cond: cond.buf,
            cond_rows,
            step_k: Default::default(),
            belief,
            x: x.buf,
            eps: eps.buf,
            step_scratch_bytes,
            step_act_bytes,
            _weights: wbufs,
        })
    }

    /// Uploads the belief (NaN as 0) and runs the encoders; once per plan.
    pub fn set_belief(&self, ctx: &GpuContext, kernels: &NnKernels, belief: &[f32]) -> Result<()> {
        if belief.len() != self.height * self.width {
            return Err(Error::invalid(
                "belief",
                format!("{} cells given, the network was built for {}", belief.len(), self.height * self.width),
            ));
        }
        let clean: Vec<f32> = belief.iter().map(|v| if v.is_finite() { *v } else { 0.0 }).collect();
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
        let row = (self.cond_rows * 4) as u64;
        enc.copy_buffer_to_buffer(&self.cond_table, self.step_k.get() as u64 * row, &self.cond, 0, row);
        self.step.record(kernels, enc, 0..self.step.ops.len());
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
            let (i, o) = (dims[l], dims[l + 1]);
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
