//! The WGSL CLIP towers against candle-transformers' CLIP on a random small configuration,
//! and checkpoint errors naming the file and tensor.
mod common;

use diffippo_gpu::gpu::GpuContext;
use diffippo_gpu::kernels::nn::{GemmPath, NnKernels};
use diffippo_gpu::model::clip::candle::CandleClip;
use diffippo_gpu::model::clip::gpu::GpuClip;
use diffippo_gpu::model::clip::trainable::TrainableClip;
use diffippo_gpu::model::clip::{ClipConfig, ClipWeights};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn seed() -> u64 {
    let s = std::env::var("DIFFIPPO_TEST_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
    });
    eprintln!("DIFFIPPO_TEST_SEED={s}");
    s
}

fn small_json() -> serde_json::Value {
    serde_json::json!({
        "projection_dim": 32,
        "logit_scale_init_value": 2.6592,
        "text_config": {"vocab_size": 100, "hidden_size": 64, "intermediate_size": 128,
                        "num_hidden_layers": 2, "num_attention_heads": 4, "max_position_embeddings": 16},
        "vision_config": {"hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 2,
                          "num_attention_heads": 4, "image_size": 32, "patch_size": 8}
    })
}

fn small() -> ClipConfig {
    serde_json::from_value(small_json()).unwrap()
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

#[test]
fn towers_match_candle_transformers() {
    let Some(ctx) = common::gpu() else { return };
    let s = seed();
    let mut rng = ChaCha8Rng::seed_from_u64(s);
    let dir = tempfile::tempdir().unwrap();
    ClipWeights::random(small(), s).unwrap().save(dir.path(), &small_json()).unwrap();
    let w = ClipWeights::load(dir.path()).unwrap();
    let reference = CandleClip::new(&w).unwrap();
    // both paths: tiled GEMMs + workgroup attention (GPUs), direct GEMMs + barrier-free
    // attention rows (CPU adapters)
    for gemm in [GemmPath::Tiled, GemmPath::Direct] {
        eprintln!("{gemm:?} path");
        towers_match_on(&ctx, &reference, GpuClip::with_gemm(&ctx, w.clone(), gemm).unwrap(), &mut rng);
    }
    // and the plain twins of the 8-lane subgroup kernels (nn_gemm, nn_attn_rows), which
    // adapters without such subgroups run on the direct path
    eprintln!("Direct path without subgroups");
    let plain = NnKernels::with_subgroups(&ctx, false).unwrap().with_gemm(GemmPath::Direct);
    assert!(!plain.subgroups);
    towers_match_on(
        &ctx,
        &reference,
        GpuClip::with_kernels(&ctx, w.clone(), std::sync::Arc::new(plain)).unwrap(),
        &mut rng,
    );
}

fn towers_match_on(ctx: &GpuContext, reference: &CandleClip, gpu: GpuClip, rng: &mut ChaCha8Rng) {
    let b = 3;
    let pixels: Vec<f32> = (0..b * 3 * 32 * 32).map(|_| rng.random_range(-2.0f32..2.0)).collect();
    let tower = gpu.vision(ctx, b).unwrap();
    // the direct path's attention rows take the last layer for the class tokens alone
    assert_eq!(tower.pooled_last_layer, gpu.kernels().gemm == GemmPath::Direct);
    let got = gpu.embed_images(ctx, &tower, &pixels).unwrap();
    let want = reference.image_features(&pixels, b, 3, 32).unwrap();
    common::assert_close("image embeddings", &f64s(&got), &f64s(&want), 1e-4, 1e-4);
    assert!(gpu.read_dense(ctx, &tower).is_err(), "a plain tower has no dense head");
    // the dense head (every token through the last layer's value path) against its twin, and
    // the same class embeddings from the tower that carries it
    let tower = gpu.vision_dense(ctx, b).unwrap();
    let got = gpu.embed_images(ctx, &tower, &pixels).unwrap();
    common::assert_close("image embeddings, dense tower", &f64s(&got), &f64s(&want), 1e-4, 1e-4);
    let dense = gpu.read_dense(ctx, &tower).unwrap();
    let twin = TrainableClip::from_weights(&gpu.weights).unwrap();
    let x = candle_core::Tensor::from_vec(pixels.clone(), (b, 3, 32, 32), &candle_core::Device::Cpu).unwrap();
    let want_dense: Vec<f32> = twin.value_features(&x).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    assert_eq!(dense.len(), b * 17 * 32);
    common::assert_close("dense embeddings", &f64s(&dense), &f64s(&want_dense), 1e-4, 1e-4);
    // the layers share their buffers: a second batch through the same tower owes nothing to
    // the first
    let pixels: Vec<f32> = (0..b * 3 * 32 * 32).map(|_| rng.random_range(-2.0f32..2.0)).collect();
    let got = gpu.embed_images(ctx, &tower, &pixels).unwrap();
    let want = reference.image_features(&pixels, b, 3, 32).unwrap();
    common::assert_close("image embeddings, second batch", &f64s(&got), &f64s(&want), 1e-4, 1e-4);

    let (bt, l) = (2, 12);
    let mut ids: Vec<u32> = (0..bt * l).map(|_| rng.random_range(1..98)).collect();
    ids[5] = 99; // the end token (largest id) of the first text mid-sequence
    ids[l + 11] = 99;
    let tower = gpu.text(ctx, bt, l).unwrap();
    let got = gpu.embed_texts(ctx, &tower, &ids).unwrap();
    let want = reference.text_features(&ids, bt, l).unwrap();
    common::assert_close("text embeddings", &f64s(&got), &f64s(&want), 1e-4, 1e-4);
}

#[test]
fn tower_memory_does_not_grow_with_depth() {
    let Some(ctx) = common::gpu() else { return };
    let bytes = |layers: usize| {
        let mut j = small_json();
        j["vision_config"]["num_hidden_layers"] = layers.into();
        j["text_config"]["num_hidden_layers"] = layers.into();
        let w = ClipWeights::random(serde_json::from_value(j).unwrap(), 3).unwrap();
        let gpu = GpuClip::with_kernels(&ctx, w, std::sync::Arc::new(NnKernels::new(&ctx).unwrap())).unwrap();
        (gpu.vision(&ctx, 4).unwrap().scratch_bytes, gpu.text(&ctx, 2, 12).unwrap().scratch_bytes)
    };
    let (v2, t2) = bytes(2);
    let (v6, t6) = bytes(6);
    assert_eq!(v2, v6, "vision tower scratch bytes, 2 against 6 layers");
    assert_eq!(t2, t6, "text tower scratch bytes, 2 against 6 layers");
}

#[test]
fn bad_checkpoints_name_the_file_and_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = ClipWeights::random(small(), 1).unwrap();
    w.tensors.remove("vision_model.encoder.layers.1.mlp.fc2.bias");
    w.save(dir.path(), &small_json()).unwrap();
    let e = ClipWeights::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("vision_model.encoder.layers.1.mlp.fc2.bias") && e.contains("model.safetensors"), "{e}");
    let mut w = ClipWeights::random(small(), 1).unwrap();
    w.tensors.get_mut("text_projection.weight").unwrap().shape = vec![64, 32];
    w.save(dir.path(), &small_json()).unwrap();
    let e = ClipWeights::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("text_projection.weight") && e.contains("[64, 32]"), "{e}");
    let empty = tempfile::tempdir().unwrap();
    let e = ClipWeights::load(empty.path()).unwrap_err().to_string();
    assert!(e.contains("config.json") && e.contains("openai/clip-vit-base-patch32"), "{e}");
}

#[test]
fn tokenizer_wraps_the_tokenizers_crate_with_clip_rules() {
    use diffippo_gpu::model::clip::ClipTokenizer;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/tokenizer/tiny_clip_tokenizer.json");
    let tok = ClipTokenizer::load(&path, 77).unwrap();
    let long = "a burning building ".repeat(40);
    let awkward = [
        "a satellite photo of a burning building.",
        "",
        "   Burning   BUILDING!!! ",
        "smoke, fire & ash: 100% (really?)",
        "café naïve façade",
        "火事の建物 🔥🏠",
        "it's the house's roof, isn't it?",
        "tab\tand\nnewline",
        long.as_str(),
    ];
    for text in awkward {
        let ids = tok.encode(text).unwrap();
        assert_eq!(ids.len(), 77, "{text:?}");
        assert_eq!(ids[0], tok.start, "{text:?}");
        let direct: Vec<u32> = tok.inner().encode(text, true).unwrap().get_ids().to_vec();
        assert_eq!(direct.first(), Some(&tok.start), "the post-processor adds the start token");
        assert_eq!(direct.last(), Some(&tok.end), "the post-processor adds the end token");
        if direct.len() <= 77 {
            assert_eq!(&ids[..direct.len()], &direct[..], "{text:?}");
            assert!(ids[direct.len()..].iter().all(|&i| i == tok.end), "padded with the end token");
        } else {
            assert_eq!(&ids[..76], &direct[..76], "{text:?}");
            assert_eq!(ids[76], tok.end, "truncation keeps the end token last");
        }
        // pooling position (first largest id) is the end of the real text
        let pos = ids.iter().position(|&i| i == tok.end).unwrap();
        assert_eq!(pos, direct.len().min(77) - 1, "{text:?}");
    }
    // normalisation: case and runs of whitespace do not change the ids
    assert_eq!(tok.encode("Burning  Building").unwrap(), tok.encode("burning building").unwrap());
    assert_ne!(tok.encode("burning building").unwrap(), tok.encode("burning bridge").unwrap());
    assert!(ClipTokenizer::load(std::path::Path::new("/nonexistent/tokenizer.json"), 77).is_err());
}

mod generator {
    use super::*;
    use diffippo_gpu::belief::openvocab::{self, BeliefParams, Threshold};
    use diffippo_gpu::model::clip::ClipTokenizer;

    fn tokenizer() -> ClipTokenizer {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/tokenizer/tiny_clip_tokenizer.json");
        ClipTokenizer::load(&path, 16).unwrap()
    }

    /// The small CLIP with a vocabulary as large as the test tokenizer's, saved and loaded
    /// back as a checkpoint directory.
    fn small_clip(ctx: &GpuContext) -> GpuClip {
        let mut j = small_json();
        j["text_config"]["vocab_size"] = serde_json::json!(634);
        let cfg: ClipConfig = serde_json::from_value(j.clone()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        ClipWeights::random(cfg, 3).unwrap().save(dir.path(), &j).unwrap();
        let kernels = std::sync::Arc::new(NnKernels::new(ctx).unwrap());
        GpuClip::with_kernels(ctx, ClipWeights::load(dir.path()).unwrap(), kernels).unwrap()
    }

    #[test]
    fn text_tower_runs_only_up_to_the_last_end_token() {
        let Some(ctx) = common::gpu() else { return };
        let gpu = small_clip(&ctx);
        let tok = tokenizer();
        let prompts = vec!["fire".to_string(), "a burning building".to_string()];
        let (ids, len) = openvocab::prompt_ids(&tok, &prompts).unwrap();
        assert_eq!(ids.len(), 2 * len);
        let full: Vec<u32> = prompts.iter().flat_map(|p| tok.encode(p).unwrap()).collect();
        let longest = full.chunks(16).map(diffippo_gpu::model::clip::pooled_position).max().unwrap();
        assert_eq!(len, longest + 1);
        assert!(len < 16, "{len} of 16 positions");
        // the embeddings of the whole context, unit-normalised as text_embeddings does
        let tower = gpu.text(&ctx, 2, 16).unwrap();
        let want = gpu.embed_texts(&ctx, &tower, &full).unwrap();
        let got = openvocab::text_embeddings(&ctx, &gpu, &tok, &prompts, &["{}".to_string()]).unwrap();
        let pd = got[0].len();
        for (q, g) in got.iter().enumerate() {
            let w = &want[q * pd..(q + 1) * pd];
            let norm = w.iter().map(|v| v * v).sum::<f32>().sqrt();
            let w: Vec<f64> = w.iter().map(|v| (v / norm) as f64).collect();
            common::assert_close(&format!("text {q}"), &f64s(g), &w, 1e-5, 1e-5);
        }
    }

    #[test]
    fn crop_kernel_matches_its_twin() {
        let Some(ctx) = common::gpu() else { return };
        let s = seed();
        let mut rng = ChaCha8Rng::seed_from_u64(s);
        let gpu = small_clip(&ctx);
        let (h, w) = (70, 90);
        let rgb: Vec<f32> = (0..h * w * 3).map(|_| rng.random_range(0.0f32..255.0)).collect();
        // windows larger, equal and smaller than the model's 32 px input
        for win in [64usize, 32, 20] {
            let origins =
                [(0usize, 0usize), (w - win, h - win), (rng.random_range(0..w - win), rng.random_range(0..h - win))];
            let tower = gpu.vision(&ctx, origins.len()).unwrap();
            let image = diffippo_gpu::gpu::upload(&ctx, "image", &rgb);
            let o: Vec<f32> = origins.iter().flat_map(|&(x, y)| [x as f32, y as f32]).collect();
            let obuf = diffippo_gpu::gpu::upload(&ctx, "origins", &o);
            let crops = gpu.crops(&ctx, &image, h, w, win, &obuf, &tower);
            gpu.embed_crops(&ctx, &crops, &tower).unwrap();
            let got = gpu.read_input(&ctx, &tower).unwrap();
            let want: Vec<f64> =
                origins.iter().flat_map(|&(x, y)| openvocab::crop_cpu(&rgb, w, x, y, win, 32)).collect();
            // both round to 8 bits like PIL, so a value at a rounding boundary may land one
            // level (1 / 255 / std) apart between f32 and f64; nothing else may differ
            let level = 1.0 / 255.0 / 0.26130258;
            let mut flips = 0;
            for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                let d = (*g as f64 - w).abs();
                if d > 1e-4 + 1e-4 * w.abs() {
                    assert!(d < 1.1 * level, "crops win {win}: value {k} differs by {d}");
                    flips += 1;
                }
            }
            eprintln!("crops win {win}: {flips} of {} values one 8-bit level apart", got.len());
            assert!(flips * 200 < got.len(), "too many rounding flips: {flips}");
        }
    }

    #[test]
    fn post_processing_steps() {
        // windows cover the image, the last flush with the border
        let o = openvocab::windows(300, 500, 224, 112);
        assert_eq!(o, vec![(0, 0), (112, 0), (224, 0), (276, 0), (0, 76), (112, 76), (224, 76), (276, 76)]);
        // aggregation: the mean over covering windows, by hand on a 4 x 4 grid
        let a = openvocab::aggregate(&[1.0, 3.0], &[(0, 0), (2, 0)], 2, 4, 4, 4);
        assert_eq!(&a[0..4], &[1.0, 1.0, 3.0, 3.0]);
        assert!(a[8].is_nan(), "uncovered cells have no score");
        let o = openvocab::aggregate(&[1.0, 3.0], &[(0, 0), (1, 0)], 3, 3, 4, 4);
        assert_eq!(o[1], 2.0, "a cell under both windows averages them");
        // squares at fractional positions against the plain definition, on random squares
        let mut rng = ChaCha8Rng::seed_from_u64(seed());
        for _ in 0..20 {
            let (h, w, n) =
                (rng.random_range(5..120usize), rng.random_range(5..120usize), rng.random_range(2..40usize));
            let sq: Vec<[f64; 3]> = (0..rng.random_range(1..30))
                .map(|_| {
                    [rng.random_range(-10.0..w as f64), rng.random_range(-10.0..h as f64), rng.random_range(0.5..60.0)]
                })
                .collect();
            let sc: Vec<f64> = sq.iter().map(|_| rng.random_range(-1.0..1.0)).collect();
            let got = openvocab::aggregate_squares(&sc, &sq, h, w, n);
            for i in 0..n {
                for j in 0..n {
                    let (cy, cx) = ((i as f64 + 0.5) * h as f64 / n as f64, (j as f64 + 0.5) * w as f64 / n as f64);
                    let inside: Vec<f64> = sq
                        .iter()
                        .zip(&sc)
                        .filter(|([x, y, s], _)| cx >= *x && cx < x + s && cy >= *y && cy < y + s)
                        .map(|(_, &v)| v)
                        .collect();
                    let want = inside.iter().sum::<f64>() / inside.len() as f64;
                    let g = got[i * n + j];
                    assert!(if inside.is_empty() { g.is_nan() } else { (g - want).abs() < 1e-12 }, "cell {i},{j}");
                }
            }
        }
        // a window's patches tile it row-major, as the tower orders its patch tokens
        let p: Vec<[f64; 3]> = openvocab::patch_squares(10, 20, 112, 8).collect();
        assert_eq!(
            (p.len(), p[0], p[1], p[8], p[63]),
            (64, [10.0, 20.0, 14.0], [24.0, 20.0, 14.0], [10.0, 34.0, 14.0], [108.0, 118.0, 14.0])
        );
        // standardising: mean 0, deviation 1 over the finite cells; NaN stays
        let mut v = vec![1.0, 2.0, f64::NAN, 3.0, 6.0];
        openvocab::standardise(&mut v);
        let f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        assert!(v[2].is_nan() && f.iter().sum::<f64>().abs() < 1e-12);
        assert!((f.iter().map(|x| x * x).sum::<f64>() / 4.0 - 1.0).abs() < 1e-12);
        let mut flat = vec![2.0; 4];
        openvocab::standardise(&mut flat);
        assert_eq!(flat, vec![0.0; 4]);
        // Otsu splits a bimodal sample between its modes
        let v: Vec<f64> = (0..200)
            .map(|i| if i % 2 == 0 { 0.2 + (i % 7) as f64 * 0.01 } else { 0.8 - (i % 5) as f64 * 0.01 })
            .collect();
        let t = openvocab::otsu(&v);
        assert!(v.iter().all(|&x| (x < t) == (x < 0.5)), "otsu {t} must separate the two modes");
        let pct = openvocab::threshold_level(
            &(0..101).map(|i| i as f64 / 100.0).collect::<Vec<_>>(),
            Threshold::Percentile(30.0),
        )
        .unwrap();
        assert!((pct - 0.3).abs() < 1e-12);
        assert_eq!("fixed:0.4".parse::<Threshold>().unwrap(), Threshold::Fixed(0.4));
        assert!(
            "fixed:2".parse::<Threshold>().is_err()
                && "percentile:101".parse::<Threshold>().is_err()
                && "median".parse::<Threshold>().is_err()
        );
        // smoothing keeps a constant map and spreads a spike symmetrically
        let mut spike = vec![0.0; 81];
        spike[40] = 1.0;
        let sm = openvocab::gaussian_smooth(&spike, 9, 1.0);
        assert!((sm.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        assert!((sm[39] - sm[41]).abs() < 1e-12 && (sm[31] - sm[49]).abs() < 1e-12 && sm[40] > sm[39]);
    }

    #[test]
    fn belief_from_an_image_has_the_requested_shape_and_thresholds() {
        let Some(ctx) = common::gpu() else { return };
        let gpu = small_clip(&ctx);
        let tok = tokenizer();
        let (h, w) = (96, 128);
        let rgb: Vec<f32> = (0..h * w * 3).map(|i| ((i * 7919) % 256) as f32).collect();
        let p = BeliefParams {
            window: 32,
            stride: 16,
            size: 24,
            batch: 8,
            threshold: Threshold::Percentile(25.0),
            ..Default::default()
        };
        let (b, scores, t) = openvocab::generate(&ctx, &gpu, &tok, &rgb, h, w, "burning building", &p).unwrap();
        assert_eq!((b.height, b.width), (24, 24));
        assert_eq!(t.windows, openvocab::windows(h, w, 32, 16).len());
        assert_eq!(scores.len(), t.windows);
        // 35 windows in five equal batches of at most 8, and their scores those of one batch
        assert_eq!((t.windows, t.batch), (35, 7));
        let (_, one, t1) = openvocab::generate(
            &ctx,
            &gpu,
            &tok,
            &rgb,
            h,
            w,
            "burning building",
            &BeliefParams { batch: 35, ..p.clone() },
        )
        .unwrap();
        assert_eq!(t1.batch, 35);
        common::assert_close("scores in one batch", &one, &scores, 1e-5, 1e-5);
        assert!(scores.iter().all(|s| s.abs() <= 1.0 + 1e-6), "cosine similarities");
        let removed = b.data.iter().filter(|v| v.is_nan()).count();
        assert!((100..=190).contains(&removed), "about a quarter of 576 cells removed, got {removed}");
        assert!(b.data.iter().filter(|v| !v.is_nan()).all(|&v| (0.0..=1.0).contains(&v)));
        // the same inputs give the same map; another query another one
        let (b2, ..) = openvocab::generate(&ctx, &gpu, &tok, &rgb, h, w, "burning building", &p).unwrap();
        assert_eq!(format!("{:?}", b.data), format!("{:?}", b2.data));
        let p2 =
            BeliefParams { negatives: vec!["road".into(), "tree".into()], threshold: Threshold::None, ..p.clone() };
        let (b3, s3, _) = openvocab::generate(&ctx, &gpu, &tok, &rgb, h, w, "burning building", &p2).unwrap();
        assert!(s3.iter().all(|s| (0.0..=1.0).contains(s)), "with negatives scores are probabilities");
        assert!(b3.data.iter().all(|v| !v.is_nan()));
        // the dense map: the same window scores, another map, in [0, 1], reproducible
        let pd = BeliefParams { dense: 0.5, ..p.clone() };
        let (b4, s4, _) = openvocab::generate(&ctx, &gpu, &tok, &rgb, h, w, "burning building", &pd).unwrap();
        common::assert_close("window scores with the dense head", &s4, &scores, 1e-5, 1e-5);
        assert_ne!(format!("{:?}", b4.data), format!("{:?}", b.data));
        assert!(b4.data.iter().filter(|v| !v.is_nan()).all(|&v| (0.0..=1.0).contains(&v)));
        let (b5, ..) = openvocab::generate(&ctx, &gpu, &tok, &rgb, h, w, "burning building", &pd).unwrap();
        assert_eq!(format!("{:?}", b4.data), format!("{:?}", b5.data));
    }
}

mod cli {
    use super::*;
    use std::process::Command;

    fn run(args: &[&str]) -> std::process::Output {
        let mut c = Command::new(env!("CARGO_BIN_EXE_diffippo-gpu"));
        c.env_remove("DIFFIPPO_ADAPTER");
        c.args(args).output().expect("binary runs")
    }

    fn checkpoint() -> tempfile::TempDir {
        let mut j = small_json();
        j["text_config"]["vocab_size"] = serde_json::json!(634);
        let cfg: ClipConfig = serde_json::from_value(j.clone()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        ClipWeights::random(cfg, 4).unwrap().save(dir.path(), &j).unwrap();
        let tok = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/tokenizer/tiny_clip_tokenizer.json");
        std::fs::copy(tok, dir.path().join("tokenizer.json")).unwrap();
        dir
    }

    #[test]
    fn bench_clip_reports_the_towers_and_the_belief_map_parts() {
        let Some(_ctx) = common::gpu() else { return };
        // from another directory: the bench's tokenizer is built into the binary
        let dir = tempfile::tempdir().unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_diffippo-gpu"))
            .env_remove("DIFFIPPO_ADAPTER")
            .current_dir(dir.path())
            .args(["bench", "clip", "--batch", "2", "--image", "336", "--repeats", "1", "--json"])
            .output()
            .expect("binary runs");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(j["batch"], 2);
        for key in ["gpu_vision_ms", "cpu_vision_ms", "gpu_text_ms", "cpu_text_ms", "gpu_belief_s"] {
            assert!(j[key].as_f64().is_some_and(|v| v > 0.0), "{key} in {j}");
        }
        // a 336 px image holds 2 x 2 windows of 224 at stride 112: two batches of two
        let t = &j["belief_timings"];
        assert_eq!((t["windows"].as_u64(), t["batch"].as_u64()), (Some(4), Some(2)), "{j}");
        assert!(t["windows_s"].as_f64().unwrap() > 0.0 && t["text_s"].as_f64().unwrap() > 0.0);
        // belief's defaults: 112 px windows at stride 56, 5 x 5 of them, in batches of two
        let t = &j["default_belief_timings"];
        assert_eq!((t["windows"].as_u64(), t["batch"].as_u64()), (Some(25), Some(2)), "{j}");
        assert!(j["gpu_vision_dense_ms"].as_f64().is_some_and(|v| v > 0.0));
    }

    #[test]
    fn belief_with_a_missing_checkpoint_says_where_to_get_one() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out");
        let img = dir.path().join("x.png");
        image::RgbImage::new(64, 64).save(&img).unwrap();
        let missing = dir.path().join("no-such-clip");
        let o = run(&[
            "belief",
            "--image",
            img.to_str().unwrap(),
            "--query",
            "fire",
            "--clip",
            missing.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2));
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            e.contains("no-such-clip/config.json")
                && e.contains("openai/clip-vit-base-patch32")
                && e.contains("tokenizer.json")
                && e.contains("without --clip"),
            "{e}"
        );
        assert!(!out.exists(), "no output without a model");
    }

    #[test]
    fn belief_without_a_checkpoint_uses_the_shipped_clip_and_the_default_query() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out");
        let img = dir.path().join("x.png");
        image::RgbImage::from_fn(300, 300, |x, y| image::Rgb([(x % 256) as u8, (y % 256) as u8, 90]))
            .save(&img)
            .unwrap();
        let o = run(&["belief", "--image", img.to_str().unwrap(), "--out", out.to_str().unwrap(), "--json"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(j["query"], "burning building");
        assert!(j["clip"].as_str().unwrap().contains("weights/clip-aerial"), "{j}");
        assert!(out.join("belief.npy").exists());
    }

    #[test]
    fn belief_and_clip_embed_write_their_outputs() {
        if common::gpu().is_none() {
            return;
        }
        let ck = checkpoint();
        let dir = tempfile::tempdir().unwrap();
        let img = dir.path().join("scene.png");
        image::RgbImage::from_fn(120, 80, |x, y| image::Rgb([(x * 2) as u8, (y * 3) as u8, ((x + y) % 256) as u8]))
            .save(&img)
            .unwrap();
        let out = dir.path().join("b");
        let o = run(&[
            "belief",
            "--image",
            img.to_str().unwrap(),
            "--query",
            "burning building",
            "--clip",
            ck.path().to_str().unwrap(),
            "--window",
            "40",
            "--stride",
            "20",
            "--size",
            "32",
            "--threshold",
            "otsu",
            "--out",
            out.to_str().unwrap(),
            "--json",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        for f in ["belief.npy", "belief.png", "overlay.png", "mask.png", "belief.json"] {
            assert!(out.join(f).exists(), "{f} missing");
        }
        let b = diffippo_gpu::map::BeliefMap::load(&out.join("belief.npy")).unwrap();
        assert_eq!((b.height, b.width), (32, 32));
        let j: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("belief.json")).unwrap()).unwrap();
        assert_eq!(j["params"]["window"], 40);
        assert_eq!(j["params"]["threshold"]["kind"], "otsu");
        assert_eq!(j["removed_cells"].as_u64().unwrap() as usize, b.data.iter().filter(|v| v.is_nan()).count());
        let ov = image::open(out.join("overlay.png")).unwrap();
        assert_eq!((ov.width(), ov.height()), (120, 80));

        let o = run(&[
            "clip-embed",
            "--clip",
            ck.path().to_str().unwrap(),
            "--image",
            img.to_str().unwrap(),
            "--text",
            "fire",
            "--text",
            "a road",
            "--json",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let e: Vec<f64> = j["images"][0]["embedding"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(e.len(), 32);
        assert!((e.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-4, "unit-normalised");
        let cos = j["cosine"][0].as_array().unwrap();
        assert_eq!(cos.len(), 2);
        let t: Vec<f64> = j["texts"][0]["embedding"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let dot: f64 = e.iter().zip(&t).map(|(a, b)| a * b).sum();
        assert!((dot - cos[0].as_f64().unwrap()).abs() < 1e-4);
    }
}

#[test]
fn crop_resampling_matches_pil_bicubic() {
    // tests/golden/make_crop_golden.py: PIL's Image.resize(BICUBIC) of windows of a fixed image
    use diffippo_gpu::belief::openvocab::crop_cpu;
    let g: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/crops_pil.json")).unwrap(),
    )
    .unwrap();
    let (w, h) = (g["width"].as_u64().unwrap() as usize, g["height"].as_u64().unwrap() as usize);
    let rgb: Vec<f32> = (0..h * w * 3)
        .map(|i| ((i / 3 % w) * 37 + (i / 3 / w) * 91 + (i % 3) * 53 + ((i / 3 % w) * (i / 3 / w)) % 29) % 256)
        .map(|v| v as f32)
        .collect();
    let mean = [0.48145466, 0.4578275, 0.40821073];
    let std = [0.26862954, 0.26130258, 0.27577711];
    let mut worst = 0.0f64;
    let mut off = 0usize;
    let mut n = 0usize;
    for c in g["cases"].as_array().unwrap() {
        let u = |k: &str| c[k].as_u64().unwrap() as usize;
        let (x0, y0, win, s) = (u("x0"), u("y0"), u("win"), u("size"));
        let ours = crop_cpu(&rgb, w, x0, y0, win, s);
        for ch in 0..3 {
            let pil = c["rgb"][ch].as_array().unwrap();
            for (k, p) in pil.iter().enumerate() {
                let v = (ours[ch * s * s + k] * std[ch] + mean[ch]) * 255.0;
                let d = (v - p.as_f64().unwrap()).abs();
                worst = worst.max(d);
                off += (d > 0.5) as usize;
                n += 1;
            }
        }
    }
    eprintln!("crop resampling vs PIL: {off} of {n} values differ, by at most {worst:.2} levels");
    assert!(worst <= 1.01, "within one 8-bit level of PIL, worst {worst}");
    assert!(off * 20 < n, "at most 5 % of values off by one level ({off} of {n})");
}

/// The sha256 the manifest records for `file` (a path under weights/).
fn manifest_sha(file: &str) -> String {
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/weights/manifest.json")).unwrap())
            .unwrap();
    m["files"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["file"] == file)
        .unwrap_or_else(|| panic!("{file} not in the manifest"))["sha256"]
        .as_str()
        .unwrap()
        .to_string()
}

#[test]
fn the_shipped_clip_is_the_file_the_manifest_names_and_loads_in_the_hugging_face_layout() {
    use diffippo_gpu::model::clip::{SHIPPED_DIR, SHIPPED_SAFETENSORS};
    use sha2::Digest;
    let on_disk = std::fs::read(format!("{}/{SHIPPED_DIR}/model.safetensors", env!("CARGO_MANIFEST_DIR"))).unwrap();
    assert_eq!(on_disk, SHIPPED_SAFETENSORS, "the binary embeds the file in the repository");
    let sha = format!("{:x}", sha2::Sha256::digest(&on_disk));
    assert_eq!(sha, manifest_sha("clip-aerial/model.safetensors"));
    // the directory loads as any Hugging Face checkpoint does, and as the embedded copy
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(SHIPPED_DIR);
    let (a, _) = diffippo_gpu::app::belief::load_clip(Some(&dir)).unwrap();
    let (b, tok) = diffippo_gpu::app::belief::load_clip(None).unwrap();
    assert_eq!(a.tensors.len(), b.tensors.len());
    assert!(a.tensors.iter().all(|(n, t)| b.tensors[n].data == t.data));
    assert!(tok.encode("burning building").unwrap().len() == a.config.text_config.max_position_embeddings);
}

#[test]
fn the_shipped_clip_believes_the_fire_more_than_the_rest_of_a_town_it_never_saw() {
    let Some(engine) = common::engine() else { return };
    let (w, tok) = diffippo_gpu::app::belief::load_clip(None).unwrap();
    let spec = diffippo_gpu::world::WorldSpec {
        seed: 4242,
        size_m: 1000.0,
        gsd: 1.0,
        style: diffippo_gpu::world::Style::Suburb,
        fires: 1,
    };
    let world = diffippo_gpu::world::generate(&spec).unwrap();
    let clip = GpuClip::new(&engine, w).unwrap();
    let rgb: Vec<f32> = world.rgb.iter().map(|&v| v as f32).collect();
    let p = diffippo_gpu::belief::openvocab::BeliefParams::default();
    let (belief, _, _) = diffippo_gpu::belief::openvocab::generate(
        &engine.ctx,
        &clip,
        &tok,
        &rgb,
        world.height,
        world.width,
        "burning building",
        &p,
    )
    .unwrap();
    let n = p.size;
    let fire = &world.meta.fires[0];
    // the fire's source in cells (grid frame: x east from the left, y south from the top)
    let m = world.meta.metres_per_px;
    let col = ((fire.source[0] - world.meta.origin[0]) / m) * n as f64 / world.width as f64;
    let row = ((world.meta.origin[1] - fire.source[1]) / m) * n as f64 / world.height as f64;
    let at = belief.data[(row as usize).min(n - 1) * n + (col as usize).min(n - 1)] as f64;
    let mean = belief.data.iter().map(|&v| v as f64).sum::<f64>() / belief.data.len() as f64;
    eprintln!("belief at the fire {at:.3}, town mean {mean:.3}");
    assert!(at > mean + 0.2, "belief at the fire {at:.3} against the town's mean {mean:.3}");
}

#[test]
fn the_dense_map_places_a_road_better_than_the_window_mean() {
    use diffippo_gpu::app::train_clip::{belief_eval, QueryTarget};
    use diffippo_gpu::belief::openvocab::BeliefParams;
    let Some(engine) = common::engine() else { return };
    let (w, tok) = diffippo_gpu::app::belief::load_clip(None).unwrap();
    // a town no training drew (the held-out seeds are 9000xx, training 25 and 26)
    let spec = diffippo_gpu::world::WorldSpec {
        seed: 4243,
        size_m: 560.0,
        gsd: 1.0,
        style: diffippo_gpu::world::Style::Dense,
        fires: 1,
    };
    let q = [QueryTarget { query: "a road".into(), target: "road".into() }];
    let auc = |dense: f64| {
        let p = BeliefParams { window: 112, stride: 56, size: 128, dense, ..Default::default() };
        belief_eval(&engine, &w, &tok, &[spec], &q, &p).unwrap().queries[0].mean_auc
    };
    let (mean, dense) = (auc(0.0), auc(0.5));
    eprintln!("road AUC: window mean {mean:.3}, with the dense map {dense:.3}");
    assert!(dense > mean + 0.05 && dense > 0.8, "road AUC {dense:.3} with the dense map, {mean:.3} without");
}
