//! The WGSL network against the candle reference: every layer kind and the whole network
//! on random weights and inputs (seed printed; DIFFIPPO_TEST_SEED replays).
mod common;

use diffippo_gpu::gpu::shaders::consts::flags::{EPI_BIAS, EPI_GELU, EPI_QUICK_GELU};
use diffippo_gpu::kernels::nn::winograd::Tile;
use diffippo_gpu::kernels::nn::{GemmPath, Kernel, NnKernels, Winograd};
use diffippo_gpu::model::unet::candle::CandleUnet;
use diffippo_gpu::model::unet::GpuUnet;
use diffippo_gpu::model::unet::{UnetConfig, Weights};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn seed() -> u64 {
    let s = std::env::var("DIFFIPPO_TEST_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
    });
    eprintln!("DIFFIPPO_TEST_SEED={s}");
    s
}

fn randn(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.5f32..1.5)).collect()
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

fn whole_network(cfg: UnetConfig, b: usize, t: usize, h: usize, w: usize) {
    whole_network_on(cfg, b, t, h, w, None, true, Winograd::Auto)
}

/// `subgroups` false: the plain twins of the 8-lane subgroup kernels.
#[allow(clippy::too_many_arguments)]
fn whole_network_on(
    cfg: UnetConfig,
    b: usize,
    t: usize,
    h: usize,
    w: usize,
    gemm: Option<GemmPath>,
    subgroups: bool,
    winograd: Winograd,
) {
    let Some(ctx) = common::gpu() else { return };
    let s = seed();
    let mut rng = ChaCha8Rng::seed_from_u64(s);
    let weights = Weights::random(&cfg, s ^ 1).unwrap();
    let mut kernels = NnKernels::with_subgroups(&ctx, subgroups).unwrap();
    if let Some(g) = gemm {
        kernels = kernels.with_gemm(g);
    }
    kernels.winograd = winograd;
    eprintln!("GEMM path {:?}, subgroups {}, Winograd {winograd:?}", kernels.gemm, kernels.subgroups);
    let net = GpuUnet::new(&ctx, &kernels, &weights, b, t, h, w).unwrap();
    // the block convolutions' lengths: 4 a level down, 4 in the middle, 4 a level up (all but
    // the deepest), 1 at the end
    let levels = cfg.dim_mults.len();
    let at = |l: usize| t >> l;
    let mut lengths: Vec<usize> = (0..levels).flat_map(|l| [at(l); 4]).collect();
    lengths.extend([at(levels - 1); 4]);
    lengths.extend((0..levels - 1).rev().flat_map(|l| [at(l + 1); 4]));
    lengths.push(t);
    let direct = kernels.gemm == GemmPath::Direct;
    for (tile, kernel) in [(Tile::F4, Kernel::WinoIn), (Tile::F3, Kernel::WinoIn3)] {
        let want = lengths.iter().filter(|&&tl| direct && winograd.tile(b, tl) == Some(tile)).count();
        let got = net.step.ops.iter().filter(|o| o.kernel == kernel).count();
        assert_eq!(got, want, "block convolutions by Winograd {tile:?}");
    }
    if direct && winograd != Winograd::Never && winograd != Winograd::Auto {
        assert!(lengths.iter().all(|&tl| winograd.tile(b, tl).is_some()));
    }
    // bench unet --against repeat=...: the ops of the repeated kernels are dispatched twice in
    // a row, the others once, in the graph's order
    let ops = &net.step.ops;
    let n = ops.len();
    let key = |o: &diffippo_gpu::kernels::nn::Op| (o.label.clone(), o.kernel);
    let once: Vec<_> = diffippo_gpu::bench::repeated(ops, &[]).map(key).collect();
    assert_eq!(once, ops.iter().map(key).collect::<Vec<_>>());
    let twice = [ops[0].kernel, ops[n - 1].kernel];
    let got: Vec<_> = diffippo_gpu::bench::repeated(ops, &twice).map(key).collect();
    let want: Vec<_> =
        ops.iter().flat_map(|o| std::iter::repeat_n(key(o), if twice.contains(&o.kernel) { 2 } else { 1 })).collect();
    assert!(got.len() > n && got == want, "repeat {twice:?}");
    // layers write into buffers that no later op reads (checked by the results below)
    let (asked, held) = net.step_act_bytes;
    eprintln!("step: {asked} bytes of activations in {held} bytes of buffers");
    assert!(held * 3 < asked, "{asked} bytes of activations in {held} bytes of buffers: they are not reused");
    let belief: Vec<f32> = (0..h * w).map(|_| rng.random_range(0.0f32..1.0)).collect();
    let x = randn(&mut rng, b * t * cfg.transition_dim);
    net.set_belief(&ctx, &kernels, &belief).unwrap();
    let reference = CandleUnet::new(&weights).unwrap();
    // two steps on the same encoders: each evaluation takes its own row of the per-plan
    // conditioning table
    let k1 = rng.random_range(0..cfg.n_timesteps);
    let k2 = (k1 + 1 + rng.random_range(0..cfg.n_timesteps - 1)) % cfg.n_timesteps;
    for k in [k1, k2] {
        let got = net.denoise(&ctx, &kernels, &x, k).unwrap();
        let want = reference.forward(&x, b, t, k as f32, &belief, h, w).unwrap();
        common::assert_close(&format!("unet eps, step {k}"), &f64s(&got), &f64s(&want), 1e-4, 1e-4);
    }
    let err = net.denoise(&ctx, &kernels, &x, cfg.n_timesteps).unwrap_err().to_string();
    assert!(err.contains("step") && err.contains(&cfg.n_timesteps.to_string()), "{err}");
}

#[test]
fn tiny_network_matches_candle() {
    whole_network(UnetConfig::tiny(), 3, 16, 32, 32);
}

#[test]
fn small_network_on_a_box_filtered_belief_matches_candle() {
    // the shipped size: its encoders see the 256 x 256 map box-filtered to 128 x 128
    whole_network(UnetConfig { horizon: 32, ..UnetConfig::small() }, 2, 32, 256, 256);
}

#[test]
fn tiny_network_with_pose_features_matches_candle() {
    // the pose features read at each pose of the sample (nn_posefeat against PoseMaps), on a
    // map that is not square so that the two axes cannot be swapped unnoticed
    whole_network(UnetConfig { pose_grid: 8, ..UnetConfig::tiny() }, 3, 16, 24, 40);
}

#[test]
fn tiny_network_with_winograd_on_its_long_levels_matches_candle() {
    // one trajectory of 144 steps: Winograd (F(3, 5)) pays at T = 144, 72 and 36 but not at 18,
    // so the uploaded weight forms must follow the level of each block
    whole_network(UnetConfig::tiny(), 1, 144, 32, 32);
}

#[test]
fn both_gemm_paths_match_candle() {
    // whichever path the adapter picks by default, the other one is checked here too
    whole_network_on(UnetConfig::tiny(), 2, 24, 30, 34, Some(GemmPath::Tiled), true, Winograd::Auto);
    // the direct path with and without Winograd block convolutions
    whole_network_on(UnetConfig::tiny(), 2, 24, 30, 34, Some(GemmPath::Direct), true, Winograd::Always);
    whole_network_on(UnetConfig::tiny(), 2, 24, 30, 34, Some(GemmPath::Direct), true, Winograd::Never);
    // the direct path's plain kernels, which stand in for the 8-lane subgroup ones elsewhere
    // (and F(4, 5) everywhere: at these sizes the best tile is F(3, 5))
    whole_network_on(UnetConfig::tiny(), 2, 24, 30, 34, Some(GemmPath::Direct), false, Winograd::F4);
}

mod layers {
    use super::*;
    use candle_core::{Device, Tensor};
    use diffippo_gpu::gpu::{download, upload};
    use diffippo_gpu::kernels::nn::builder::{Act, Builder, Cond};
    use diffippo_gpu::kernels::nn::Graph;
    use diffippo_gpu::model::unet::gpu::{self as unet_gpu, upload_weights, BlockForms};

    struct Setup {
        ctx: diffippo_gpu::gpu::GpuContext,
        kernels: NnKernels,
        weights: Weights,
        reference: CandleUnet,
    }

    fn setup() -> Option<(Setup, ChaCha8Rng)> {
        let ctx = common::gpu()?;
        let s = seed();
        let weights = Weights::random(&UnetConfig::tiny(), s).unwrap();
        let kernels = NnKernels::new(&ctx).unwrap();
        let reference = CandleUnet::new(&weights).unwrap();
        Some((Setup { ctx, kernels, weights, reference }, ChaCha8Rng::seed_from_u64(s ^ 7)))
    }

    fn run(s: &Setup, g: &Graph) {
        let mut enc = s.ctx.device.create_command_encoder(&Default::default());
        g.record(&s.kernels, &mut enc, 0..g.ops.len());
        s.ctx.queue.submit([enc.finish()]);
    }

    fn tensor(v: &[f32], shape: &[usize]) -> Tensor {
        Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap()
    }

    fn flat(t: &Tensor) -> Vec<f64> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap().into_iter().map(|v| v as f64).collect()
    }

    fn act(ctx: &diffippo_gpu::gpu::GpuContext, rng: &mut ChaCha8Rng, b: usize, c: usize, t: usize) -> (Act, Tensor) {
        let v = randn(rng, b * c * t);
        (Act { buf: upload(ctx, "x", &v), c, t }, tensor(&v, &[b, c, t]))
    }

    fn check(s: &Setup, what: &str, got: &wgpu::Buffer, want: &Tensor) {
        let w = flat(want);
        let g: Vec<f64> = f64s(&download(&s.ctx, got, w.len()).unwrap());
        common::assert_close(what, &g, &w, 1e-4, 1e-4);
    }

    #[test]
    fn conv1d_kernels() {
        let Some((s, mut rng)) = setup() else { return };
        let (b, t) = (3, 18);
        let wb = upload_weights(&s.ctx, &s.weights, s.kernels.gemm, BlockForms::All).unwrap().0;
        // k5 pad 2 (block conv), concat input, k1 residual, k3 stride 2 (downsample); T = 18
        // and 9 leave column quads that straddle two batch elements (nn_im2col_conv)
        let (x, xt) = act(&s.ctx, &mut rng, b, 32, t);
        let (x2, x2t) = act(&s.ctx, &mut rng, b, 32, t);
        let (xs, xst) = act(&s.ctx, &mut rng, b, 16, t);
        let mut bl = Builder::new(&s.ctx, &s.kernels, &wb, b);
        let y5 = bl.conv1d("ups.1.0.block1.block.0", &x, Some(&x2), 16, 5, 1, 2, true, false, None);
        let (r, rt) = act(&s.ctx, &mut rng, b, 16, t);
        let y1 = bl.conv1d("ups.1.0.residual", &x, Some(&x2), 16, 1, 1, 0, true, false, Some(&r));
        let yd = bl.conv1d("downs.1.3.conv", &xs, None, 16, 3, 2, 1, true, false, None);
        let (xu, xut) = act(&s.ctx, &mut rng, b, 16, 8);
        let yu = bl.conv1d("ups.1.3.conv", &xu, None, 16, 4, 2, 1, true, true, None);
        // T = 9: the column quads of both output parities straddle batch elements
        let (xu9, xu9t) = act(&s.ctx, &mut rng, b, 16, 9);
        let yu9 = bl.conv1d("ups.1.3.conv", &xu9, None, 16, 4, 2, 1, true, true, None);
        let g = bl.graph;
        run(&s, &g);
        let cat = Tensor::cat(&[&xt, &x2t], 1).unwrap();
        let rf = &s.reference;
        check(&s, "conv1d k5 concat", &y5.buf, &rf.ups[1].rtb0.block1.conv.forward(&cat).unwrap());
        let want1 = (rf.ups[1].rtb0.residual.as_ref().unwrap().forward(&cat).unwrap() + &rt).unwrap();
        check(&s, "conv1d k1 + res", &y1.buf, &want1);
        check(&s, "conv1d k3 stride 2", &yd.buf, &rf.downs[1].down.as_ref().unwrap().forward(&xst).unwrap());
        let wt = tensor(&s.weights.get("ups.1.3.conv.weight").data, &[16, 16, 4]);
        let bt = tensor(&s.weights.get("ups.1.3.conv.bias").data, &[16, 1]);
        let want_u = xut.conv_transpose1d(&wt, 1, 0, 2, 1, 1).unwrap().broadcast_add(&bt).unwrap();
        check(&s, "conv_transpose1d k4 stride 2", &yu.buf, &want_u);
        let want_u9 = xu9t.conv_transpose1d(&wt, 1, 0, 2, 1, 1).unwrap().broadcast_add(&bt).unwrap();
        check(&s, "conv_transpose1d k4 stride 2, T = 9", &yu9.buf, &want_u9);
    }

    /// nn_wino_in and nn_wino_out against their CPU twins (src/kernels/nn/winograd.rs) on fresh
    /// random inputs, at lengths with partial tiles and quads of tile columns that straddle
    /// batch elements or run past the last column, with and without a second input; and the
    /// block convolution they make, through conv1d, against candle at short lengths.
    #[test]
    fn winograd_block_convolution() {
        use diffippo_gpu::kernels::nn::builder::panel_at;
        use diffippo_gpu::kernels::nn::winograd;
        let Some((mut s, mut rng)) = setup() else { return };
        let no_weights = std::collections::HashMap::new();
        let shapes = [(3, 5, 3, 18), (2, 4, 0, 1), (1, 3, 2, 7), (2, 6, 0, 9), (1, 2, 0, 16)];
        for (tile, (b, c1, c2, t)) in [Tile::F4, Tile::F3].into_iter().flat_map(|k| shapes.map(|sh| (k, sh))) {
            let np = tile.points();
            let (x, _) = act(&s.ctx, &mut rng, b, c1, t);
            let (x2, _) = act(&s.ctx, &mut rng, b, c2.max(1), t);
            let x2 = (c2 > 0).then(|| Act { c: c2, ..x2 });
            let mut bl = Builder::new(&s.ctx, &s.kernels, &no_weights, b);
            let (v, _) = bl.winograd_input(tile, "wino in", &x, x2.as_ref());
            let (ncols, quads) = bl.winograd_columns(tile, t);
            let cout = 3;
            let prod = randn(&mut rng, np * cout * 4 * quads);
            let bias = randn(&mut rng, cout);
            let (r, _) = act(&s.ctx, &mut rng, b, cout, t);
            let out = Act { buf: diffippo_gpu::gpu::scratch(&s.ctx, "y", b * cout * t), c: cout, t };
            let (pb, bb) = (upload(&s.ctx, "prod", &prod), upload(&s.ctx, "bias", &bias));
            bl.winograd_output(tile, "wino out", &pb, cout, t, Some(&bb), Some(&r), &out);
            run(&s, &bl.graph);
            // the twin on concat(x, x2), batch element by element
            let xs = download(&s.ctx, &x.buf, b * c1 * t).unwrap();
            let x2s = x2.as_ref().map(|a| download(&s.ctx, &a.buf, b * c2 * t).unwrap()).unwrap_or_default();
            let cin = c1 + c2;
            let mut cat = Vec::new();
            for bi in 0..b {
                cat.extend_from_slice(&xs[bi * c1 * t..(bi + 1) * c1 * t]);
                cat.extend_from_slice(&x2s[bi * c2 * t..(bi + 1) * c2 * t]);
            }
            let want = winograd::input(tile, &cat, b, cin, t);
            let npad = ncols.div_ceil(32) * 32;
            let gv = download(&s.ctx, &v, np * cin * npad).unwrap();
            let mut got = Vec::new();
            for p in 0..np {
                for ci in 0..cin {
                    for n in 0..ncols {
                        got.push(gv[p * cin * npad + panel_at(n, ci, cin)] as f64);
                    }
                }
            }
            let what = format!("{tile:?} input transform {b}x{cin}x{t}");
            common::assert_close(&what, &got, &f64s(&want), 1e-5, 1e-5);
            let rs = download(&s.ctx, &r.buf, b * cout * t).unwrap();
            let want: Vec<f64> = winograd::output(tile, &prod, b, cout, t, Some(&bias))
                .iter()
                .zip(&rs)
                .map(|(y, r)| (y + r) as f64)
                .collect();
            let got = f64s(&download(&s.ctx, &out.buf, b * cout * t).unwrap());
            common::assert_close(&format!("{tile:?} output transform {b}x{cout}x{t}"), &got, &want, 1e-5, 1e-5);
        }
        // the whole convolution with each tile (on the direct path; the tiled path runs its own
        // kernel) at lengths shorter than a tile, a quad of tiles, and batch 3
        let wb = upload_weights(&s.ctx, &s.weights, s.kernels.gemm, BlockForms::All).unwrap().0;
        for (mode, kernel) in [(Winograd::F4, Kernel::WinoIn), (Winograd::F3, Kernel::WinoIn3)] {
            s.kernels.winograd = mode;
            for t in [1, 2, 3, 5, 13] {
                let (x, xt) = act(&s.ctx, &mut rng, 3, 32, t);
                let (x2, x2t) = act(&s.ctx, &mut rng, 3, 32, t);
                let mut bl = Builder::new(&s.ctx, &s.kernels, &wb, 3);
                let y = bl.conv1d("ups.1.0.block1.block.0", &x, Some(&x2), 16, 5, 1, 2, true, false, None);
                let direct = s.kernels.gemm == GemmPath::Direct;
                assert_eq!(bl.graph.ops.iter().any(|o| o.kernel == kernel), direct, "by Winograd {mode:?}");
                run(&s, &bl.graph);
                let cat = Tensor::cat(&[&xt, &x2t], 1).unwrap();
                let want = s.reference.ups[1].rtb0.block1.conv.forward(&cat).unwrap();
                check(&s, &format!("conv1d k5 concat, {mode:?}, T = {t}"), &y.buf, &want);
            }
        }
    }

    #[test]
    fn norms_attention_and_blocks() {
        let Some((s, mut rng)) = setup() else { return };
        let (b, t) = (2, 8);
        let (wb, offsets, rows) = upload_weights(&s.ctx, &s.weights, s.kernels.gemm, BlockForms::All).unwrap();
        let cfg = s.weights.config.clone();
        let td = cfg.time_dim;
        let emb = randn(&mut rng, b * td);
        let embt = tensor(&emb, &[b, td]);
        // [emb, mish(emb)] as the network builds it
        let mish: Vec<f32> =
            flat(&diffippo_gpu::model::unet::candle::mish(&embt).unwrap()).into_iter().map(|v| v as f32).collect();
        let mut emb2 = Vec::new();
        for i in 0..b {
            emb2.extend_from_slice(&emb[i * td..(i + 1) * td]);
            emb2.extend_from_slice(&mish[i * td..(i + 1) * td]);
        }
        let emb2 = upload(&s.ctx, "emb2", &emb2);
        let mut bl = Builder::new(&s.ctx, &s.kernels, &wb, b);
        let cond = Cond { buf: diffippo_gpu::gpu::scratch(&s.ctx, "cond", b * rows), row_stride: rows, offsets };
        bl.linear("cond", &emb2, b, 1, [2 * td, 0, 1], 2 * td, rows, &cond.buf, [rows, 0, 1], 0, EPI_BIAS, None);
        let (x, xt) = act(&s.ctx, &mut rng, b, 16, t);
        let (x32, x32t) = act(&s.ctx, &mut rng, b, 32, t);
        let gn = bl.group_norm("downs.1.0.block1.block.2", &x, cfg.groups, true, None, None);
        let ln = bl.layer_norm("downs.1.2.fn.norm", &x);
        let rf = &s.reference;
        let rtb_res = unet_gpu::rtb(&mut bl, &rf.downs[2].rtb0, &x, None, &cond);
        let rtb_id = unet_gpu::rtb(&mut bl, &rf.downs[2].rtb1, &x32, None, &cond);
        let attn = unet_gpu::attn_block(&mut bl, &rf.downs[2].attn, &x32);
        let g = bl.graph;
        run(&s, &g);
        let want_gn =
            diffippo_gpu::model::unet::candle::mish(&rf.downs[1].rtb0.block1.norm.forward(&xt).unwrap()).unwrap();
        check(&s, "group norm + mish", &gn.buf, &want_gn);
        check(&s, "channel layer norm", &ln.buf, &rf.downs[1].attn.norm.forward(&xt).unwrap());
        check(
            &s,
            "residual temporal block (1x1 residual, FiLM)",
            &rtb_res.buf,
            &rf.downs[2].rtb0.forward(&xt, &embt).unwrap(),
        );
        check(&s, "residual temporal block (identity)", &rtb_id.buf, &rf.downs[2].rtb1.forward(&x32t, &embt).unwrap());
        check(&s, "linear attention block", &attn.buf, &rf.downs[2].attn.forward(&x32t).unwrap());
    }

    #[test]
    fn linear_attention_with_heads_of_32() {
        // the authors' heads of 32 take nn_linattn_sg on 8-lane subgroups (the tiny network's
        // heads of 8 do not); T = 9 leaves an odd last step and a short last output block
        let Some(ctx) = common::gpu() else { return };
        let s = seed();
        let cfg = UnetConfig { attn_dim_head: 32, ..UnetConfig::tiny() };
        let weights = Weights::random(&cfg, s).unwrap();
        let reference = CandleUnet::new(&weights).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(s ^ 11);
        let kernels = NnKernels::new(&ctx).unwrap();
        let mut st = Setup { ctx, kernels, weights, reference };
        let wb = upload_weights(&st.ctx, &st.weights, GemmPath::Direct, BlockForms::All).unwrap().0;
        for subgroups in [true, false] {
            st.kernels = NnKernels::with_subgroups(&st.ctx, subgroups).unwrap().with_gemm(GemmPath::Direct);
            let cpu = st.ctx.info.device_type == wgpu::DeviceType::Cpu;
            assert!(!subgroups || !cpu || st.kernels.subgroups, "llvmpipe has 8-lane subgroups");
            for t in [9, 24] {
                let (x, xt) = act(&st.ctx, &mut rng, 2, 32, t);
                let mut bl = Builder::new(&st.ctx, &st.kernels, &wb, 2);
                let attn = unet_gpu::attn_block(&mut bl, &st.reference.downs[2].attn, &x);
                let g = bl.graph;
                run(&st, &g);
                let what = format!("linear attention, heads of 32, T = {t}, subgroups {subgroups}");
                check(&st, &what, &attn.buf, &st.reference.downs[2].attn.forward(&xt).unwrap());
            }
        }
    }

    #[test]
    fn encoders_time_embedding_and_cross_attention() {
        let Some((s, mut rng)) = setup() else { return };
        let cfg = s.weights.config.clone();
        let (h, w) = (37, 30); // odd sizes: conv2d padding and uneven adaptive pooling bins
        let belief: Vec<f32> = (0..h * w).map(|_| rng.random_range(0.0f32..1.0)).collect();
        let (wb, ..) = upload_weights(&s.ctx, &s.weights, s.kernels.gemm, BlockForms::All).unwrap();
        let bt = tensor(&belief, &[1, 1, h, w]);
        let rf = &s.reference;
        // encoders through the network's own per-plan graph
        let net = GpuUnet::new(&s.ctx, &s.kernels, &s.weights, 2, 16, h, w).unwrap();
        net.set_belief(&s.ctx, &s.kernels, &belief).unwrap();
        let _ = net;
        // the same layers one by one, to name the failing one
        let mut bl = Builder::new(&s.ctx, &s.kernels, &wb, 1);
        let bbuf = upload(&s.ctx, "belief", &belief);
        let (c1, h1, w1) = bl.conv2d_mish("belief_encoder.net.0", &bbuf, 1, h, w, cfg.belief_channels[0]);
        let pooled = bl.pool("pool", &c1, cfg.belief_channels[0], h1, w1, 3, true);
        let g = bl.graph;
        run(&s, &g);
        let want_c1 = rf.belief_encoder.convs[0].forward(&bt).unwrap();
        check(&s, "conv2d stride 2 + mish", &c1, &want_c1);
        let want_pool = diffippo_gpu::model::unet::candle::adaptive_avg_pool2d(&want_c1, 3).unwrap();
        let want_tok =
            want_pool.reshape((1, cfg.belief_channels[0], 9)).unwrap().transpose(1, 2).unwrap().contiguous().unwrap();
        check(&s, "adaptive average pool (tokens)", &pooled, &want_tok);

        // time embedding -> context, and cross-attention over tokens
        let tokens = rf.belief_token_encoder.forward(&bt).unwrap();
        let tok: Vec<f32> = flat(&tokens).into_iter().map(|v| v as f32).collect();
        cross_attention_matches(&s, &s.weights, rf, &mut rng, &tok, 2, "cross-attention over belief tokens");
    }

    /// The mid-block cross-attention (to_kv on `tok`, (N, mid) row-major, then attention of
    /// a random (b = 2, mid, t) input over it) against the reference.
    fn cross_attention_matches(
        s: &Setup,
        weights: &Weights,
        rf: &CandleUnet,
        rng: &mut ChaCha8Rng,
        tok: &[f32],
        t: usize,
        what: &str,
    ) {
        let cfg = &weights.config;
        let (wb, ..) = upload_weights(&s.ctx, weights, s.kernels.gemm, BlockForms::All).unwrap();
        let (b, mid) = (2, cfg.mid_dim());
        let n_tok = tok.len() / mid;
        let inner = cfg.cross_heads * cfg.cross_dim_head;
        let tokens = tensor(tok, &[1, n_tok, mid]);
        let mut bl = Builder::new(&s.ctx, &s.kernels, &wb, b);
        let tok_buf = upload(&s.ctx, "tokens", tok);
        let kv = diffippo_gpu::gpu::scratch(&s.ctx, "kv", n_tok * 2 * inner);
        bl.linear(
            "mid_cross_attn.to_kv",
            &tok_buf,
            n_tok,
            1,
            [mid, 0, 1],
            mid,
            2 * inner,
            &kv,
            [2 * inner, 0, 1],
            0,
            0,
            None,
        );
        let (x, xt) = act(&s.ctx, rng, b, mid, t);
        let out = unet_gpu::cross_attention(&mut bl, &rf.mid_cross_attn, &x, &kv, n_tok);
        let g = bl.graph;
        run(s, &g);
        let want = (&xt + rf.mid_cross_attn.forward(&xt, &tokens.repeat((b, 1, 1)).unwrap()).unwrap()).unwrap();
        check(s, what, &out.buf, &want);
    }

    /// Cross-attention over as many tokens as a 256 x 256 belief gives (1024), where a
    /// long softmax shows summation errors that 9 tokens hide.
    #[test]
    fn cross_attention_over_1024_tokens() {
        let Some((s, mut rng)) = setup() else { return };
        // the authors' sizes: 6 heads of 32
        let weights = Weights::random(&UnetConfig::default(), seed()).unwrap();
        let reference = CandleUnet::new(&weights).unwrap();
        let tok = randn(&mut rng, 1024 * weights.config.mid_dim());
        cross_attention_matches(&s, &weights, &reference, &mut rng, &tok, 3, "cross-attention over 1024 tokens");
        // the plain attention rows, which stand in for the 8-lane subgroup kernel elsewhere
        let plain = Setup { kernels: NnKernels::with_subgroups(&s.ctx, false).unwrap(), ..s };
        let what = "cross-attention over 1024 tokens, no subgroups";
        cross_attention_matches(&plain, &weights, &reference, &mut rng, &tok, 3, what);
    }
}

#[test]
fn full_size_network_matches_candle() {
    // the authors' configuration at the default plan shape (K = 5, horizon 144, 256 x 256)
    whole_network(UnetConfig::default(), 5, 144, 256, 256);
}

#[test]
fn reference_conv2d_matches_a_direct_loop() {
    // candle's own conv2d is wrong for some of these shapes (see conv2d_3x3_s2)
    let mut rng = ChaCha8Rng::seed_from_u64(seed());
    for (cin, h, w) in [(1usize, 9usize, 7usize), (8, 8, 8), (4, 16, 16), (3, 5, 6)] {
        let co = 5;
        let inp = randn(&mut rng, cin * h * w);
        let wt = randn(&mut rng, co * cin * 9);
        let x = candle_core::Tensor::from_vec(inp.clone(), (1, cin, h, w), &candle_core::Device::Cpu).unwrap();
        let k = candle_core::Tensor::from_vec(wt.clone(), (co, cin, 3, 3), &candle_core::Device::Cpu).unwrap();
        let y: Vec<f32> =
            diffippo_gpu::model::unet::candle::conv2d_3x3_s2(&x, &k).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let (ho, wo) = ((h - 1) / 2 + 1, (w - 1) / 2 + 1);
        let mut want = vec![0f64; co * ho * wo];
        for o in 0..co {
            for oy in 0..ho {
                for ox in 0..wo {
                    let mut s = 0f64;
                    for ci in 0..cin {
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let (iy, ix) = ((oy * 2 + ky) as i64 - 1, (ox * 2 + kx) as i64 - 1);
                                if iy >= 0 && ix >= 0 && iy < h as i64 && ix < w as i64 {
                                    s += inp[(ci * h + iy as usize) * w + ix as usize] as f64
                                        * wt[((o * cin + ci) * 3 + ky) * 3 + kx] as f64;
                                }
                            }
                        }
                    }
                    want[(o * ho + oy) * wo + ox] = s;
                }
            }
        }
        common::assert_close(&format!("conv2d {cin}x{h}x{w}"), &f64s(&y), &want, 1e-5, 1e-5);
    }
}

#[test]
fn gemm_epilogue_activations_match_candle() {
    // quick_gelu and exact (erf) GELU of the CLIP MLPs, on both GEMM paths
    let Some(ctx) = common::gpu() else { return };
    let s = seed();
    let mut rng = ChaCha8Rng::seed_from_u64(s);
    let (rows, i, o) = (7, 24, 20);
    let x = randn(&mut rng, rows * i);
    let w: Vec<f32> = randn(&mut rng, o * i);
    let b: Vec<f32> = randn(&mut rng, o);
    let dev = candle_core::Device::Cpu;
    let xt = candle_core::Tensor::from_vec(x.clone(), (rows, i), &dev).unwrap();
    let wt = candle_core::Tensor::from_vec(w.clone(), (o, i), &dev).unwrap();
    let bt = candle_core::Tensor::from_vec(b.clone(), o, &dev).unwrap();
    let lin = xt.matmul(&wt.t().unwrap()).unwrap().broadcast_add(&bt).unwrap();
    for gemm in [GemmPath::Tiled, GemmPath::Direct] {
        let kernels = NnKernels::new(&ctx).unwrap().with_gemm(gemm);
        let mut bufs = std::collections::HashMap::new();
        let wdata = if gemm == GemmPath::Direct {
            diffippo_gpu::kernels::nn::builder::transpose_a(&w, &[o, i], false)
        } else {
            w.clone()
        };
        bufs.insert("l.weight".to_string(), diffippo_gpu::gpu::upload(&ctx, "w", &wdata));
        bufs.insert("l.bias".to_string(), diffippo_gpu::gpu::upload(&ctx, "b", &b));
        for (flag, name) in [(EPI_QUICK_GELU, "quick_gelu"), (EPI_GELU, "gelu")] {
            let mut bl = diffippo_gpu::kernels::nn::builder::Builder::new(&ctx, &kernels, &bufs, 1);
            let xb = diffippo_gpu::gpu::upload(&ctx, "x", &x);
            let y = diffippo_gpu::gpu::scratch(&ctx, "y", rows * o);
            bl.linear("l", &xb, rows, 1, [i, 0, 1], i, o, &y, [o, 0, 1], 0, EPI_BIAS | flag, None);
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            bl.graph.record(&kernels, &mut enc, 0..bl.graph.ops.len());
            ctx.queue.submit([enc.finish()]);
            let got = diffippo_gpu::gpu::download(&ctx, &y, rows * o).unwrap();
            let want = if flag == EPI_QUICK_GELU {
                (&lin * candle_nn::ops::sigmoid(&(&lin * 1.702).unwrap()).unwrap()).unwrap()
            } else {
                lin.gelu_erf().unwrap()
            };
            let want: Vec<f32> = want.flatten_all().unwrap().to_vec1().unwrap();
            common::assert_close(&format!("{name} ({gemm:?})"), &f64s(&got), &f64s(&want), 1e-5, 1e-4);
        }
    }
}

/// shaders/nn_gemm_sg.wgsl is generated by tools/gen_gemm_sg.py; the committed shader must be
/// what the generator writes, so an edit to one without the other fails here. Needs python3
/// (on the machines CI runs on); without it the test says so and fails under CI=true.
#[test]
fn generated_gemm_kernel_matches_its_generator() {
    let root = env!("CARGO_MANIFEST_DIR");
    let out = match std::process::Command::new("python3").arg(format!("{root}/tools/gen_gemm_sg.py")).arg("8").output()
    {
        Ok(o) => o,
        Err(e) => {
            assert!(std::env::var("CI").is_err(), "python3 is needed to check tools/gen_gemm_sg.py: {e}");
            eprintln!("skipped: no python3 ({e})");
            return;
        }
    };
    assert!(out.status.success(), "gen_gemm_sg.py failed: {}", String::from_utf8_lossy(&out.stderr));
    let committed = std::fs::read_to_string(format!("{root}/shaders/nn_gemm_sg.wgsl")).unwrap();
    assert!(
        String::from_utf8_lossy(&out.stdout) == committed,
        "shaders/nn_gemm_sg.wgsl differs from `python3 tools/gen_gemm_sg.py 8`: regenerate it"
    );
}

/// The candle network is the one to train: built on Vars it computes what the reference
/// does, every parameter gets a gradient, and the gradients match central finite
/// differences (f64).
#[test]
fn candle_network_trains() {
    use candle_core::{DType, Device, Tensor};
    let s = seed();
    let cfg = UnetConfig::tiny();
    let weights = Weights::random(&cfg, s).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(s ^ 3);
    let (b, t, hw) = (2, 16, 32);
    let x = randn(&mut rng, b * t * 4);
    let belief: Vec<f32> = (0..hw * hw).map(|_| rng.random_range(0.0f32..1.0)).collect();
    let want = CandleUnet::new(&weights).unwrap().forward(&x, b, t, 40.0, &belief, hw, hw).unwrap();
    let (net, vars) = CandleUnet::trainable(&weights, DType::F32, &Device::Cpu).unwrap();
    let got = net.forward(&x, b, t, 40.0, &belief, hw, hw).unwrap();
    common::assert_close("trainable forward", &f64s(&got), &f64s(&want), 1e-5, 1e-5);

    let (net, vars64) = CandleUnet::trainable(&weights, DType::F64, &Device::Cpu).unwrap();
    drop(vars);
    let dev = Device::Cpu;
    let xt = Tensor::from_vec(x.clone(), (b, t, 4), &dev).unwrap().to_dtype(DType::F64).unwrap();
    let bt = Tensor::from_vec(belief.clone(), (1, 1, hw, hw), &dev).unwrap().to_dtype(DType::F64).unwrap();
    let r: Vec<f64> = (0..b * t * 4).map(|_| rng.random_range(-1.0..1.0)).collect();
    let rt = Tensor::from_vec(r, (b, t, 4), &dev).unwrap();
    let loss = |net: &CandleUnet| -> Tensor {
        let emb = net.belief_encoder.forward(&bt).unwrap().repeat((b, 1)).unwrap();
        let tok = net.belief_token_encoder.forward(&bt).unwrap().repeat((b, 1, 1)).unwrap();
        (net.forward_encoded(&xt, 40.0, &emb, &tok, None).unwrap() * &rt).unwrap().sum_all().unwrap()
    };
    let grads = loss(&net).backward().unwrap();
    let data = vars64.data().lock().unwrap();
    let missing: Vec<&String> =
        data.iter().filter(|(_, v)| grads.get(v.as_tensor()).is_none()).map(|(n, _)| n).collect();
    assert!(missing.is_empty(), "parameters without a gradient: {missing:?}");
    assert_eq!(data.len(), weights.tensors.len());
    for name in [
        "final.1.bias",
        "downs.0.0.block1.block.0.weight",
        "downs.0.3.conv.weight",
        "downs.1.2.fn.fn.to_qkv.weight",
        "mid_cross_attn.to_q.weight",
        "belief_encoder.net.0.weight",
        "belief_token_encoder.conv.2.weight",
        "ups.0.3.conv.weight",
        "time_mlp.1.weight",
    ] {
        let var = &data[name];
        let g: Vec<f64> = grads.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let v0: Vec<f64> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let i = rng.random_range(0..v0.len());
        let at = |d: f64| {
            let mut v = v0.clone();
            v[i] += d;
            var.set(&Tensor::from_vec(v, var.as_tensor().shape(), &dev).unwrap()).unwrap();
            loss(&net).to_scalar::<f64>().unwrap()
        };
        let eps = 1e-5;
        let fd = (at(eps) - at(-eps)) / (2.0 * eps);
        at(0.0);
        let tol = 1e-6 + 1e-4 * fd.abs();
        assert!((g[i] - fd).abs() <= tol, "{name}[{i}]: gradient {} against finite difference {fd}", g[i]);
        eprintln!("{name}[{i}]: gradient {:.6e}, finite difference {fd:.6e}", g[i]);
    }
}

fn check_conv1d_gradient(b: usize, ci: usize, co: usize, t: usize, k: usize, pad: usize, stride: usize) {
    let dev = candle_core::Device::Cpu;
    let x = candle_core::Tensor::randn(0f64, 1., (b, ci, t), &dev).unwrap();
    let w = candle_core::Var::from_tensor(&candle_core::Tensor::randn(0f64, 1., (co, ci, k), &dev).unwrap()).unwrap();
    let y0 = diffippo_gpu::model::unet::candle::conv1d_im2col(&x, &w, pad, stride).unwrap();
    let want = x.conv1d(&w, pad, stride, 1, 1).unwrap();
    assert!((y0.clone() - want).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f64>().unwrap() < 1e-9);
    let r = candle_core::Tensor::randn(0f64, 1., y0.shape(), &dev).unwrap();
    let loss = |w: &candle_core::Tensor| {
        (diffippo_gpu::model::unet::candle::conv1d(&x, w, pad, stride).unwrap() * &r)
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f64>()
            .unwrap()
    };
    let l = (diffippo_gpu::model::unet::candle::conv1d(&x, w.as_tensor(), pad, stride).unwrap() * &r)
        .unwrap()
        .sum_all()
        .unwrap();
    let g = l.backward().unwrap();
    let gw: Vec<f64> = g.get(w.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    let w0: Vec<f64> = w.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
    let mut worst = 0f64;
    for i in 0..w0.len() {
        let f = |d: f64| {
            let mut v = w0.clone();
            v[i] += d;
            loss(&candle_core::Tensor::from_vec(v, (co, ci, k), &dev).unwrap())
        };
        let fd = (f(1e-5) - f(-1e-5)) / 2e-5;
        worst = worst.max((fd - gw[i]).abs());
    }
    assert!(worst < 1e-6, "conv1d k {k} pad {pad} stride {stride}, batch {b}: kernel gradient off by {worst:.3e}");
}
/// The network's im2col Conv1d equals candle's and its kernel gradient matches finite
/// differences for batches of more than one (where candle 0.9.2's own is wrong).
#[test]
fn network_conv1d_and_its_gradient() {
    check_conv1d_gradient(2, 3, 4, 16, 5, 2, 1);
    check_conv1d_gradient(1, 3, 4, 16, 5, 2, 1);
    check_conv1d_gradient(2, 3, 4, 16, 3, 1, 2);
    check_conv1d_gradient(2, 3, 4, 16, 2, 1, 1);
    check_conv1d_gradient(2, 3, 4, 16, 1, 0, 1);
    check_conv1d_gradient(2, 8, 8, 16, 5, 2, 1);
}

/// Direct Conv2d (square kernel, zero padding) on the host, the twin of the im2col one.
#[allow(clippy::too_many_arguments)]
fn conv2d_direct(
    x: &[f64],
    w: &[f64],
    b: usize,
    ci: usize,
    h: usize,
    wd: usize,
    co: usize,
    k: usize,
    s: usize,
    p: usize,
) -> Vec<f64> {
    let (ho, wo) = ((h + 2 * p - k) / s + 1, (wd + 2 * p - k) / s + 1);
    let mut out = vec![0.0; b * co * ho * wo];
    for n in 0..b {
        for o in 0..co {
            for oy in 0..ho {
                for ox in 0..wo {
                    let mut acc = 0.0;
                    for c in 0..ci {
                        for ky in 0..k {
                            for kx in 0..k {
                                let (iy, ix) =
                                    ((oy * s + ky) as isize - p as isize, (ox * s + kx) as isize - p as isize);
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < wd {
                                    acc += x[((n * ci + c) * h + iy as usize) * wd + ix as usize]
                                        * w[((o * ci + c) * k + ky) * k + kx];
                                }
                            }
                        }
                    }
                    out[((n * co + o) * ho + oy) * wo + ox] = acc;
                }
            }
        }
    }
    out
}

/// The im2col op of the trainable network: Conv2d and Conv1d equal direct convolutions, and
/// the gradients of input and kernel (the op's hand-written col2im backward) match central
/// finite differences, on fresh random inputs.
#[test]
fn im2col_convolutions_and_their_gradients() {
    use candle_core::{Tensor, Var};
    use diffippo_gpu::model::unet::im2col;
    let dev = candle_core::Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(rand::random());
    for &(b, ci, h, wd, co, k, s, p) in &[
        (2usize, 3usize, 9usize, 8usize, 4usize, 3usize, 2usize, 1usize),
        (3, 2, 1, 17, 3, 5, 1, 2),
        (2, 2, 1, 16, 2, 3, 2, 1),
    ] {
        let xv: Vec<f64> = (0..b * ci * h * wd).map(|_| rng.random_range(-1.0..1.0)).collect();
        let wv: Vec<f64> = (0..co * ci * k * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        let one_d = h == 1;
        let wv = if one_d { wv[..co * ci * k].to_vec() } else { wv };
        let x = Var::from_tensor(&Tensor::from_vec(xv.clone(), (b, ci, h, wd), &dev).unwrap()).unwrap();
        let wshape: Vec<usize> = if one_d { vec![co, ci, k] } else { vec![co, ci, k, k] };
        let w = Var::from_tensor(&Tensor::from_vec(wv.clone(), wshape.as_slice(), &dev).unwrap()).unwrap();
        let fwd = |x: &Tensor, w: &Tensor| -> Tensor {
            if one_d {
                im2col::conv1d(&x.squeeze(2).unwrap(), w, p, s).unwrap().flatten_all().unwrap()
            } else {
                im2col::conv2d(x, w, s, p).unwrap().flatten_all().unwrap()
            }
        };
        let y: Vec<f64> = fwd(x.as_tensor(), w.as_tensor()).to_vec1().unwrap();
        let want = if one_d {
            let tout = (wd + 2 * p - k) / s + 1;
            let mut out = vec![0.0; b * co * tout];
            for n in 0..b {
                for o in 0..co {
                    for t in 0..tout {
                        let mut acc = 0.0;
                        for c in 0..ci {
                            for kx in 0..k {
                                let i = (t * s + kx) as isize - p as isize;
                                if i >= 0 && (i as usize) < wd {
                                    acc += xv[(n * ci + c) * wd + i as usize] * wv[(o * ci + c) * k + kx];
                                }
                            }
                        }
                        out[(n * co + o) * tout + t] = acc;
                    }
                }
            }
            out
        } else {
            conv2d_direct(&xv, &wv, b, ci, h, wd, co, k, s, p)
        };
        assert_eq!(y.len(), want.len());
        for (a, e) in y.iter().zip(&want) {
            assert!((a - e).abs() <= 1e-12 + 1e-10 * e.abs(), "forward {a} against direct {e}");
        }
        let r: Vec<f64> = (0..y.len()).map(|_| rng.random_range(-1.0..1.0)).collect();
        let rt = Tensor::from_vec(r.clone(), y.len(), &dev).unwrap();
        let loss = |x: &Tensor, w: &Tensor| (fwd(x, w) * &rt).unwrap().sum_all().unwrap();
        let g = loss(x.as_tensor(), w.as_tensor()).backward().unwrap();
        for (var, vals, is_x) in [(&x, &xv, true), (&w, &wv, false)] {
            let gv: Vec<f64> = g.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            for _ in 0..12 {
                let i = rng.random_range(0..vals.len());
                let at = |d: f64| {
                    let mut v = vals.clone();
                    v[i] += d;
                    let t = Tensor::from_vec(v, var.as_tensor().shape(), &dev).unwrap();
                    let l = if is_x { loss(&t, w.as_tensor()) } else { loss(x.as_tensor(), &t) };
                    l.to_scalar::<f64>().unwrap()
                };
                let fd = (at(1e-6) - at(-1e-6)) / 2e-6;
                assert!(
                    (gv[i] - fd).abs() <= 1e-7 + 1e-6 * fd.abs(),
                    "{} [{i}]: {} against {fd}",
                    if is_x { "dx" } else { "dw" },
                    gv[i]
                );
            }
        }
    }
}

#[test]
fn coordinate_planes_let_the_encoders_tell_where_the_belief_is() {
    // the authors' encoders (convolutions, a global mean and position-free attention tokens)
    // cannot tell a blob from the same blob two token cells to the right (away from the
    // borders); with the coordinate planes they can
    let s = seed();
    let (h, w, b, t) = (96, 96, 2, 16);
    let blob = |x0: usize| -> Vec<f32> {
        (0..h * w)
            .map(|i| if (32..48).contains(&(i / w)) && (x0..x0 + 16).contains(&(i % w)) { 1.0 } else { 0.0 })
            .collect()
    };
    let (left, right, none) = (blob(24), blob(56), vec![0.0; h * w]);
    let mut rng = ChaCha8Rng::seed_from_u64(s);
    let x = randn(&mut rng, b * t * 4);
    let dist = |p: &[f32], q: &[f32]| p.iter().zip(q).map(|(u, v)| (u - v).abs()).fold(0f32, f32::max);
    let mut gaps = Vec::new();
    for coords in [false, true] {
        let cfg = UnetConfig { coord_channels: coords, horizon: t, token_grid: 6, ..UnetConfig::tiny() };
        let (planes, nh, nw) = cfg.network_belief(&left, h, w);
        assert_eq!((planes.len(), nh, nw), (cfg.belief_planes() * h * w, h, w));
        if coords {
            // x then y of each cell's centre, encoded as poses are
            let (xs, ys) = (&planes[h * w..2 * h * w], &planes[2 * h * w..]);
            let at = |r: usize, c: usize| (xs[r * w + c], ys[r * w + c]);
            assert!((at(0, 0).0 - (0.5 / w as f32 - 0.5)).abs() < 1e-6);
            assert!((at(5, 95).0 - (95.5 / w as f32 - 0.5)).abs() < 1e-6);
            assert!((at(95, 3).1 - (95.5 / h as f32 - 0.5)).abs() < 1e-6);
        }
        let weights = Weights::random(&cfg, s ^ 7).unwrap();
        assert_eq!(weights.get("belief_encoder.net.0.weight").shape[1], cfg.belief_planes());
        let net = CandleUnet::new(&weights).unwrap();
        // how far the encodings and eps move when the blob moves, against how far they move
        // when it goes
        let enc = |m: &[f32]| -> (Vec<f32>, Vec<f32>) {
            let e = net.encode(m, h, w).unwrap();
            let (e, tk) = (e.emb, e.tokens);
            (e.flatten_all().unwrap().to_vec1().unwrap(), tk.flatten_all().unwrap().to_vec1().unwrap())
        };
        let ((el, tl), (er, tr), (en, tn)) = (enc(&left), enc(&right), enc(&none));
        let emb_gap = dist(&el, &er) / dist(&el, &en);
        // the tokens of the moved blob, as a set: each matched to its nearest token
        let c = tl.len() / 36;
        let unmatched =
            tr.chunks(c).map(|q| tl.chunks(c).map(|p| dist(p, q)).fold(f32::MAX, f32::min)).fold(0f32, f32::max)
                / dist(&tl, &tn);
        let k = rng.random_range(0..cfg.n_timesteps) as f32;
        let (a, r, n) = (
            net.forward(&x, b, t, k, &left, h, w).unwrap(),
            net.forward(&x, b, t, k, &right, h, w).unwrap(),
            net.forward(&x, b, t, k, &none, h, w).unwrap(),
        );
        let eps_gap = dist(&a, &r) / dist(&a, &n);
        eprintln!("coordinates {coords}: the blob's move against its removal: embedding {emb_gap}, tokens {unmatched}, eps {eps_gap}");
        gaps.push((emb_gap, unmatched));
    }
    assert!(
        gaps[0].0 < 1e-3 && gaps[0].1 < 1e-3,
        "without coordinate planes the encoders saw the blob move: {:?}",
        gaps[0]
    );
    assert!(
        gaps[1].0 > 0.005 && gaps[1].1 > 0.1,
        "with coordinate planes the encoders hardly saw the blob move: {:?}",
        gaps[1]
    );
}

#[test]
fn pose_features_tell_each_pose_how_much_belief_is_near_and_which_way() {
    use diffippo_gpu::model::unet::pose::{PoseMaps, COUNT, SCALES};
    // one Gaussian blob at cell (x 48, y 16) of a 64 x 64 map, a removed (NaN) cell far away
    let (h, w) = (64usize, 64usize);
    let mut map: Vec<f32> = (0..h * w)
        .map(|i| {
            let (x, y) = ((i % w) as f32 - 48.0, (i / w) as f32 - 16.0);
            (-(x * x + y * y) / (2.0 * 16.0)).exp()
        })
        .collect();
    map[60 * w + 2] = f32::NAN;
    let m = PoseMaps::new(&map, h, w, 32);
    assert_eq!((m.height, m.width, m.data.len()), (32, 32, COUNT * 32 * 32));
    assert!(m.data.iter().all(|v| v.is_finite()), "a removed cell made a feature non-finite");
    // encoded position of map cell (x, y): (x + 0.5) / W - 0.5
    let enc = |x: f32, y: f32| ((x + 0.5) / w as f32 - 0.5, (y + 0.5) / h as f32 - 0.5);
    let f = |x: f32, y: f32| {
        let (cx, cy) = enc(x, y);
        m.at(cx, cy)
    };
    let (centre, far) = (f(48.0, 16.0), f(8.0, 56.0));
    assert!(centre[0] > 0.7 && far[0] < 1e-3, "value at the blob {} and far from it {}", centre[0], far[0]);
    for (s, _) in SCALES.iter().enumerate() {
        let (left, below) = (f(30.0, 16.0), f(48.0, 40.0));
        // left of the blob the belief grows with x; below it (larger y) it grows towards smaller y
        assert!(left[3 * s + 1] > 0.0 && left[3 * s + 2].abs() < 0.3 * left[3 * s + 1], "scale {s}: {left:?}");
        assert!(
            below[3 * s + 2] < 0.0 && below[3 * s + 1].abs() < 0.3 * below[3 * s + 2].abs(),
            "scale {s}: {below:?}"
        );
    }
    // the widest scale still sees the blob from the far corner, the narrowest does not
    assert!(far[3 * 2 + 1] > 1e-4 && far[3 * 2 + 2] < -1e-4 && far[1].abs() < 1e-6, "{far:?}");
    // bilinear between cell centres: halfway between two centres is the mean of the two
    let cell = |gx: usize, gy: usize| m.at((gx as f32 + 0.5) / 32.0 - 0.5, (gy as f32 + 0.5) / 32.0 - 0.5);
    let mid = m.at(21.0 / 32.0 - 0.5, 10.5 / 32.0 - 0.5);
    let (a, b) = (cell(20, 10), cell(21, 10));
    for (i, m) in mid.iter().enumerate() {
        let want = 0.5 * (a[i] + b[i]);
        assert!((m - want).abs() <= 1e-5 + 1e-4 * want.abs(), "feature {i}: {m} against {want}");
    }
    // beyond the map the border cell's features
    assert_eq!(m.at(3.0, -7.0), cell(31, 0));
    // a sample reads each pose
    let x = [enc(48.0, 16.0).0, enc(48.0, 16.0).1, 0.0, 1.0, enc(8.0, 56.0).0, enc(8.0, 56.0).1, 1.0, 0.0];
    let got = m.sample(&x, 4);
    assert_eq!(&got[..COUNT], &centre[..]);
    assert_eq!(&got[COUNT..], &far[..]);
}
