//! The trainer: a tiny network trained for a few AdamW steps on a fixed batch of smooth
//! trajectories learns (its loss falls), and training is reproducible for a seed.

use candle_core::Device;
use diffippo_gpu::model::unet::{UnetConfig, Weights};
use diffippo_gpu::train::{Batch, Trainer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn batch(seed: u64) -> Batch {
    let (b, t, hw) = (4, 16, 32);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x0 = Vec::new();
    for _ in 0..b {
        let (x, y, th) = (
            rng.random_range(-0.3f32..0.3),
            rng.random_range(-0.3f32..0.3),
            rng.random_range(0.0f32..std::f32::consts::TAU),
        );
        for s in 0..t {
            let d = s as f32 * 0.02;
            x0.extend([x + d * th.cos(), y + d * th.sin(), th.sin(), th.cos()]);
        }
    }
    let belief: Vec<f32> = (0..b * hw * hw).map(|_| rng.random_range(0.0f32..1.0)).collect();
    Batch::new(&x0, &belief, b, t, hw, hw, &Device::Cpu).unwrap()
}

/// Total losses of `steps` AdamW steps on a fixed batch: with `fixed`, at the same diffusion
/// steps and noise every time (a fixed objective), else freshly drawn.
fn losses(seed: u64, steps: usize, fixed: bool) -> Vec<f64> {
    let weights = Weights::random(&UnetConfig::tiny(), seed).unwrap();
    let mut tr = Trainer::new(&weights, 3e-3, seed, &Device::Cpu).unwrap();
    let b = batch(seed);
    let ks = [3, 40, 90, 140];
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 1);
    let noise: Vec<f32> = (0..b.x0.elem_count()).map(|_| rng.random_range(-1.7f32..1.7)).collect();
    let eps = candle_core::Tensor::from_vec(noise, b.x0.shape(), &Device::Cpu).unwrap();
    (0..steps).map(|_| if fixed { tr.step_at(&b, &ks, &eps) } else { tr.step(&b) }.unwrap().total).collect()
}

#[test]
fn a_tiny_network_learns() {
    let l = losses(5, 40, true);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (first, last) = (mean(&l[..8]), mean(&l[32..]));
    eprintln!("loss: first 8 steps {first:.4}, last 8 {last:.4}");
    assert!(l.iter().all(|v| v.is_finite()), "{l:?}");
    assert!(last < 0.7 * first, "the loss did not fall: {first:.4} -> {last:.4} ({l:?})");
}

#[test]
fn training_is_reproducible_for_a_seed() {
    assert_eq!(losses(9, 3, false), losses(9, 3, false));
}
