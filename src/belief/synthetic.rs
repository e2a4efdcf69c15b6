//! A seeded synthetic belief map (a few anisotropic Gaussians) for the demo and tests.
//! The dataset generators of the benchmark suite come in a later issue.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::BeliefMap;

/// `n` anisotropic Gaussians with random centre, axes, rotation and peak, max-combined and
/// scaled to a peak of 1.
pub fn gaussians(height: usize, width: usize, n: usize, seed: u64) -> BeliefMap {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let m = height.min(width) as f64;
    let blobs: Vec<[f64; 6]> = (0..n.max(1))
        .map(|_| {
            [
                rng.random_range(0.1..0.9) * width as f64,
                rng.random_range(0.1..0.9) * height as f64,
                rng.random_range(0.03..0.12) * m,
                rng.random_range(0.03..0.12) * m,
                rng.random_range(0.0..std::f64::consts::PI),
                rng.random_range(0.4..1.0),
            ]
        })
        .collect();
    let mut data = vec![0.0f32; height * width];
    for i in 0..height {
        for j in 0..width {
            let mut v = 0.0f64;
            for &[cx, cy, sa, sb, rot, peak] in &blobs {
                let (dx, dy) = (j as f64 - cx, i as f64 - cy);
                let (c, s) = (rot.cos(), rot.sin());
                let (u, w) = (c * dx + s * dy, -s * dx + c * dy);
                v = v.max(peak * (-0.5 * ((u / sa).powi(2) + (w / sb).powi(2))).exp());
            }
            data[i * width + j] = v as f32;
        }
    }
    let max = data.iter().copied().fold(0.0f32, f32::max).max(1e-12);
    for v in &mut data {
        *v /= max;
    }
    BeliefMap { height, width, data }
}
