//! The layer builder: records convolutions, norms, linear layers, attention and pooling into
//! a [`Graph`] over weight buffers found by name. It knows no model; the networks in
//! [`crate::model`] compose it.

use std::collections::HashMap;

use super::params::*;
use super::winograd::Tile;
use super::{gemm_groups, GemmPath, Graph, Kernel, NnKernels, Slots, LOOP_BUDGET};
use crate::gpu::shaders::consts::flags::*;
use crate::gpu::{scratch, GpuContext};

/// `flag` where `cond` holds, else 0.
pub fn on(cond: bool, flag: u32) -> u32 {
    if cond {
        flag
    } else {
        0
    }
}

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
    pub graph: Graph,
    pub batch: usize,
    /// The batch whose Winograd tile choice the block convolutions follow (`batch` unless set):
    /// a batch of several teams runs each team's sums as that team alone would.
    pub tile_batch: usize,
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
        batch: usize,
    ) -> Self {
        Builder {
            ctx,
            kernels,
            w,
            graph: Graph::new(ctx),
            batch,
            tile_batch: batch,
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

    /// Direct path: gathers the B operand with nn_im2col (`gather`: its mode and that mode's
    /// fields), then nn_gemm with A = the transposed weight `a` (see [`transpose_a`]),
    /// writing dst[y_off + (n / t) ys[0] + (n % t) ys[1] + m ys[2]].
    #[allow(clippy::too_many_arguments)]
    pub fn direct_with(
        &mut self,
        label: &str,
        gather: Im2colParams,
        src: &wgpu::Buffer,
        src2: Option<&wgpu::Buffer>,
        a: &wgpu::Buffer,
        m: usize,
        n: usize,
        kd: usize,
        t: usize,
        ys: [usize; 3],
        y_off: usize,
        flags: u32,
        bias: Option<&wgpu::Buffer>,
        res: Option<&wgpu::Buffer>,
        dst: &wgpu::Buffer,
    ) {
        let n4 = n.div_ceil(4) * 4;
        let col = self.col(kd * n.div_ceil(PANEL) * PANEL);
        let gw = Im2colParams { n4: u(n4), kd: u(kd), n: u(n), ..gather };
        let slots = Slots { src: Some(src), src2, ..Default::default() };
        // mode IM2COL_CONV_QUADS: nn_im2col_conv, four columns an invocation; the other modes
        // nn_im2col, one column an invocation
        if gather.mode == IM2COL_CONV_QUADS {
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
        flags: u32,
        batch: (usize, [usize; 3]),
        dst: &wgpu::Buffer,
    ) {
        let n4 = n.div_ceil(4) * 4;
        let m4 = m.div_ceil(4) * 4;
        let (count, zs) = batch;
        let params = GemmParams {
            m: u(m),
            n: u(n),
            kd: u(kd),
            m4: u(m4 / 4),
            n4: u(n4 / 4),
            t: u(t),
            y_sb: u(ys[0]),
            y_st: u(ys[1]),
            y_so: u(ys[2]),
            y_off: u(y_off),
            flags: flags | on(slots.bias.is_some(), EPI_BIAS) | on(slots.res.is_some(), EPI_RES),
            a_z: u(zs[0]),
            b_z: u(zs[1]),
            y_z: u(zs[2]),
            ..Default::default()
        };
        use crate::gpu::shaders::consts::{nn_gemm, nn_gemm_sg};
        // GRID x GRID invocations a workgroup, each 4 columns and ROWS rows of C
        let (kernel, rows_per, grid) = if self.kernels.subgroups {
            (Kernel::GemmSg, nn_gemm_sg::ROWS, nn_gemm_sg::GRID)
        } else {
            (Kernel::Gemm, nn_gemm::ROWS, nn_gemm::GRID)
        };
        let (rows_per, grid) = (rows_per as usize, grid as usize);
        let groups = [(n4 / 4).div_ceil(grid) as u32, m4.div_ceil(rows_per).div_ceil(grid) as u32, count as u32];
        self.graph.push(self.ctx, self.kernels, kernel, label, params, slots, dst, groups);
    }

    /// The block convolution (Conv1d K 5, stride 1, pad 2) of concat(x, x2) by Winograd
    /// F(m, 5) with `tile` (src/kernels/nn/winograd.rs): nn_wino_in / nn_wino3_in transforms the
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
        let params = WinoInParams {
            ncols: u(ncols),
            kd: u(cin),
            point_stride: u(stride),
            c1: u(x.c),
            c2: u(c2),
            t: u(x.t),
            tiles: u(tile.tiles(x.t)),
            quads: u(quads),
        };
        let slots = Slots { src: Some(&x.buf), src2: x2.map(|a| &a.buf), ..Default::default() };
        let kernel = if tile == Tile::F4 { Kernel::WinoIn } else { Kernel::WinoIn3 };
        self.graph.push(self.ctx, self.kernels, kernel, p, params, slots, &v, kernel.grid(quads * cin));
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
        let params = WinoOutParams {
            cout: u(cout),
            ncols: u(ncols),
            tiles: u(tile.tiles(t)),
            t: u(t),
            flags: on(bias.is_some(), EPI_BIAS) | on(res.is_some(), EPI_RES),
            quads: u(quads),
            ..Default::default()
        };
        let slots = Slots { src: Some(prod), bias, res: res.map(|r| &r.buf), ..Default::default() };
        let kernel = if tile == Tile::F4 { Kernel::WinoOut } else { Kernel::WinoOut3 };
        self.graph.push(self.ctx, self.kernels, kernel, p, params, slots, &out.buf, kernel.grid(cout * quads));
    }

    /// The slots of layer `p` on `x`: its scale and shift tensors `p.{names[0]}`, `p.{names[1]}`
    /// as weight and bias.
    fn layer<'s>(&self, p: &str, x: &'s wgpu::Buffer, names: [&str; 2]) -> Slots<'s>
    where
        'a: 's,
    {
        let wt = Some(self.wb(&format!("{p}.{}", names[0])));
        Slots { src: Some(x), wt, bias: Some(self.wb(&format!("{p}.{}", names[1]))), ..Default::default() }
    }

    fn wb(&self, name: &str) -> &'a wgpu::Buffer {
        let w: &'a HashMap<String, wgpu::Buffer> = self.w;
        w.get(name).unwrap_or_else(|| panic!("no GPU tensor {name} (weights are checked at load)"))
    }

    pub fn act(&self, label: &str, c: usize, t: usize) -> Act {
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
        let flags = on(bias, CONV_BIAS) | on(res.is_some(), CONV_RES) | on(transposed, CONV_TRANSPOSED);
        let params = Conv1dParams {
            batch: u(self.batch),
            c1: u(x.c),
            c2: u(c2),
            cout: u(cout),
            tin: u(x.t),
            tout: u(tout),
            k: u(k),
            stride: u(stride),
            pad: u(pad),
            flags,
            ..Default::default()
        };
        let wname = format!("{p}.weight");
        let bname = format!("{p}.bias");
        if self.kernels.gemm == GemmPath::Direct && transposed && (k, stride, pad) == (4, 2, 1) {
            // by output parity (UPSAMPLE_PHASES): two 2-tap convolutions of the input, each
            // writing every other output
            let b = if bias { Some(self.wb(&bname)) } else { None };
            let (kd, n, ys) = ((x.c + c2) * 2, self.batch * x.t, [cout * tout, 2, tout]);
            let res = res.map(|a| &a.buf);
            for ((phase, pad_p), _) in UPSAMPLE_PHASES {
                let g = Im2colParams {
                    mode: IM2COL_CONV_QUADS,
                    c1: u(x.c),
                    c2: u(c2),
                    tin: u(x.t),
                    tout: u(x.t),
                    k: u(2),
                    stride: u(1),
                    pad: u(pad_p),
                    ..Default::default()
                };
                let a = self.wb(&format!("{wname}#{phase}"));
                self.direct_with(p, g, &x.buf, x2.map(|a| &a.buf), a, cout, n, kd, x.t, ys, phase, 0, b, res, &out.buf);
            }
            return out;
        }
        let block = self.kernels.gemm == GemmPath::Direct && !transposed && (k, stride, pad) == (5, 1, 2);
        if let Some(tile) = self.kernels.winograd.tile(self.tile_batch, x.t).filter(|_| block) {
            // the block convolutions, by Winograd
            let b = if bias { Some(self.wb(&bname)) } else { None };
            self.conv1d_winograd(tile, p, x, x2, cout, b, res, &out);
            return out;
        }
        if self.kernels.gemm == GemmPath::Direct {
            // nn_im2col_conv takes K <= 5 at stride 1 or 2, nn_im2col (mode 0) the others
            let quads = !transposed && k <= 5 && (1..=2).contains(&stride);
            let g = Im2colParams {
                mode: if quads { IM2COL_CONV_QUADS } else { IM2COL_CONV },
                c1: u(x.c),
                c2: u(c2),
                tin: u(x.t),
                tout: u(tout),
                k: u(k),
                stride: u(stride),
                pad: u(pad),
                transposed: u(transposed as usize),
                ..Default::default()
            };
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
            params,
            slots,
            &out.buf,
            gemm_groups(cout, self.batch * tout),
        );
        out
    }

    /// GroupNorm of `groups` groups with affine `p`, Mish, then + time bias / FiLM from `cond`
    /// at `rtb`, + res.
    pub fn group_norm(
        &mut self,
        p: &str,
        x: &Act,
        groups: usize,
        mish: bool,
        cond: Option<(&Cond, &str)>,
        res: Option<&Act>,
    ) -> Act {
        let out = self.act(p, x.c, x.t);
        let mut params = GroupNormParams {
            batch: u(self.batch),
            c: u(x.c),
            t: u(x.t),
            groups: u(groups),
            eps: 1e-5,
            ..Default::default()
        };
        let mut flags = on(mish, GN_MISH) | on(res.is_some(), GN_RES);
        if let Some((c, rtb)) = cond {
            let off = c.offsets[rtb];
            flags |= GN_TIME_BIAS | GN_FILM;
            (params.tb_off, params.tb_sb, params.film_off, params.film_sb) =
                (u(off), u(c.row_stride), u(off + x.c), u(c.row_stride));
        }
        params.flags = flags;
        let slots = Slots {
            src2: cond.map(|c| &c.0.buf),
            res: res.map(|a| &a.buf),
            extra: cond.map(|c| &c.0.buf),
            ..self.layer(p, &x.buf, ["weight", "bias"])
        };
        // CPU adapters: the barrier-free kernel, where its loops stay under llvmpipe's cap
        let n = x.c / groups * x.t;
        if self.kernels.gemm == GemmPath::Direct && 3 * n + x.c < LOOP_BUDGET {
            let grid = [Kernel::GroupNormRows.groups(self.batch * groups), 1, 1];
            self.graph.push(self.ctx, self.kernels, Kernel::GroupNormRows, p, params, slots, &out.buf, grid);
        } else {
            let groups = [groups as u32, self.batch as u32, 1];
            self.graph.push(self.ctx, self.kernels, Kernel::GroupNorm, p, params, slots, &out.buf, groups);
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
        let params = LayerNormParams { batch: u(rows), c: u(d), t: u(1), eps: eps as f32 };
        let slots = self.layer(p, x, ["weight", "bias"]);
        self.graph.push(
            self.ctx,
            self.kernels,
            Kernel::LayerNorm,
            p,
            params,
            slots,
            out,
            [Kernel::LayerNorm.groups(rows), 1, 1],
        );
    }

    /// LayerNorm over channels with `p.g`, `p.b`.
    pub fn layer_norm(&mut self, p: &str, x: &Act) -> Act {
        let out = self.act(p, x.c, x.t);
        let params = LayerNormParams { batch: u(self.batch), c: u(x.c), t: u(x.t), eps: 1e-5 };
        let slots = self.layer(p, &x.buf, ["g", "b"]);
        let n = self.batch * x.t;
        self.graph.push(
            self.ctx,
            self.kernels,
            Kernel::LayerNorm,
            p,
            params,
            slots,
            &out.buf,
            [Kernel::LayerNorm.groups(n), 1, 1],
        );
        out
    }

    /// LinearAttention `p` of `heads` x `dh` (to_qkv, core, to_out), + res when given.
    pub fn linear_attention(&mut self, p: &str, x: &Act, heads: usize, dh: usize, res: Option<&Act>) -> Act {
        let hidden = heads * dh;
        let qkv = self.conv1d(&format!("{p}.to_qkv"), x, None, 3 * hidden, 1, 1, 0, false, false, None);
        let core = self.act(&format!("{p}.core"), hidden, x.t);
        let params = LinAttnParams {
            batch: u(self.batch),
            heads: u(heads),
            dh: u(dh),
            t: u(x.t),
            scale: (dh as f64).powf(-0.5) as f32,
            ..Default::default()
        };
        let slots = Slots { src: Some(&qkv.buf), ..Default::default() };
        // nn_linattn_sg takes heads of 32 (the authors'), on 8-lane subgroups
        let kernel = if self.kernels.subgroups && dh == 32 { Kernel::LinAttnSg } else { Kernel::LinAttn };
        self.graph.push(
            self.ctx,
            self.kernels,
            kernel,
            p,
            params,
            slots,
            &core.buf,
            [heads as u32, self.batch as u32, 1],
        );
        self.release(qkv);
        let out = self.conv1d(&format!("{p}.to_out"), &core, None, x.c, 1, 1, 0, true, false, res);
        self.release(core);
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
        flags: u32,
        res: Option<&wgpu::Buffer>,
    ) {
        if self.kernels.gemm == GemmPath::Direct {
            let g = Im2colParams {
                mode: IM2COL_LINEAR,
                lin_t: u(t),
                lin_sb: u(xs[0]),
                lin_st: u(xs[1]),
                lin_si: u(xs[2]),
                lin_mish: on(flags & EPI_MISH_IN != 0, 1),
                ..Default::default()
            };
            let b = if flags & EPI_BIAS != 0 { Some(self.wb(&format!("{p}.bias"))) } else { None };
            let a = self.wb(&format!("{p}.weight"));
            self.direct_with(
                p,
                g,
                x,
                None,
                a,
                o,
                rows,
                i,
                t,
                ys,
                y_off,
                flags & (EPI_MISH | EPI_QUICK_GELU | EPI_GELU),
                b,
                res,
                y,
            );
            return;
        }
        let params = LinearParams {
            n: u(rows),
            inputs: u(i),
            outputs: u(o),
            t: u(t),
            x_sb: u(xs[0]),
            x_st: u(xs[1]),
            x_si: u(xs[2]),
            y_sb: u(ys[0]),
            y_st: u(ys[1]),
            y_so: u(ys[2]),
            flags: flags | on(res.is_some(), EPI_RES),
            y_off: u(y_off),
        };
        let slots = Slots {
            src: Some(x),
            wt: Some(self.wb(&format!("{p}.weight"))),
            bias: if flags & EPI_BIAS != 0 { Some(self.wb(&format!("{p}.bias"))) } else { None },
            res,
            ..Default::default()
        };
        self.graph.push(self.ctx, self.kernels, Kernel::Linear, p, params, slots, y, gemm_groups(o, rows));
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
            let g = Im2colParams { mode: IM2COL_CONV2D, img_h: u(h), img_w: u(w), img_wo: u(wo), ..Default::default() };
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
        let params = Conv2dParams {
            batch: u(1),
            cin: u(cin),
            h: u(h),
            w: u(w),
            cout: u(cout),
            ho: u(ho),
            wo: u(wo),
            ..Default::default()
        };
        let slots = self.layer(p, x, ["weight", "bias"]);
        self.graph.push(
            self.ctx,
            self.kernels,
            Kernel::Conv2d,
            p,
            params,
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
        let params = PoolParams {
            batch: u(1),
            c: u(c),
            h: u(h),
            w: u(w),
            g: u(g),
            tokens: u(tokens as usize),
            ..Default::default()
        };
        let slots = Slots { src: Some(x), ..Default::default() };
        self.graph.push(
            self.ctx,
            self.kernels,
            Kernel::Pool,
            label,
            params,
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
        let params = AttnRowsParams {
            rows: u(a.rows),
            keys: u(a.keys),
            heads: u(a.heads),
            dh: u(a.dh),
            scale: (a.dh as f64).powf(-0.5) as f32,
            q_stride: u(a.q_stride),
            kv_stride: u(a.kv_stride),
            k_off: u(a.k_off),
            v_off: u(a.v_off),
            seq: u(a.seq),
            kv_per_batch: u(a.kv_per_batch),
            causal: u(a.causal as usize),
        };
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
        self.graph.push(self.ctx, self.kernels, kernel, label, params, slots, out, grid);
        true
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
pub const UPSAMPLE_PHASES: [((usize, usize), [usize; 2]); 2] = [((0, 1), [3, 1]), ((1, 0), [2, 0])];

/// A^T (panels) of one phase of a ConvTranspose1d weight (Cin, Cout, K): row kk = ci 2 + a holds
/// w[ci, m, taps[a]].
pub fn phase_a(w: &[f32], shape: &[usize], taps: [usize; 2]) -> Vec<f32> {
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
pub fn winograd_a(tile: Tile, w: &[f32], shape: &[usize]) -> Vec<f32> {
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
