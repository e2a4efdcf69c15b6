//! The WGSL CLIP towers against candle-transformers' CLIP on a random small configuration,
//! and checkpoint errors naming the file and tensor.
mod common;

use diffippo_gpu::belief::clip::{ClipConfig, ClipWeights};
use diffippo_gpu::kernels::clip::GpuClip;
use diffippo_gpu::reference::clip::CandleClip;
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
    let gpu = GpuClip::new(&ctx, w.clone()).unwrap();

    let b = 3;
    let pixels: Vec<f32> = (0..b * 3 * 32 * 32).map(|_| rng.random_range(-2.0f32..2.0)).collect();
    let tower = gpu.vision(&ctx, b).unwrap();
    let got = gpu.embed_images(&ctx, &tower, &pixels).unwrap();
    let want = reference.image_features(&pixels, b, 3, 32).unwrap();
    common::assert_close("image embeddings", &f64s(&got), &f64s(&want), 1e-4, 1e-4);

    let (bt, l) = (2, 12);
    let mut ids: Vec<u32> = (0..bt * l).map(|_| rng.random_range(1..98)).collect();
    ids[5] = 99; // the end token (largest id) of the first text mid-sequence
    ids[l + 11] = 99;
    let tower = gpu.text(&ctx, bt, l).unwrap();
    let got = gpu.embed_texts(&ctx, &tower, &ids).unwrap();
    let want = reference.text_features(&ids, bt, l).unwrap();
    common::assert_close("text embeddings", &f64s(&got), &f64s(&want), 1e-4, 1e-4);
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
    use diffippo_gpu::belief::clip::ClipTokenizer;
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
