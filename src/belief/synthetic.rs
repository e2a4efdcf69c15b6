//! A seeded synthetic belief map (a few wide anisotropic Gaussians) for the demo and tests,
//! and the Gaussian field it shares with the dataset generators (`dataset.rs`).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::map::BeliefMap;

/// Gaussians `[cx, cy, sigma_a, sigma_b, rotation, peak]`, max-combined on an H x W grid.
pub fn gaussian_field(height: usize, width: usize, g: &[[f64; 6]]) -> Vec<f64> {
    let mut out = vec![0.0; height * width];
    for (k, o) in out.iter_mut().enumerate() {
        let (x, y) = ((k % width) as f64, (k / width) as f64);
        for &[cx, cy, sa, sb, rot, peak] in g {
            let (dx, dy) = (x - cx, y - cy);
            let (c, s) = (rot.cos(), rot.sin());
            let (u, w) = (c * dx + s * dy, -s * dx + c * dy);
            *o = f64::max(*o, peak * (-0.5 * ((u / sa).powi(2) + (w / sb).powi(2))).exp());
        }
    }
    out
}

/// `n` random Gaussians `[cx, cy, sigma_a, sigma_b, rotation, peak]`: centres in `centre` of
/// each side, sigmas in `sigma` of the shorter side, peaks in `peak`.
pub fn random_gaussians(
    rng: &mut ChaCha8Rng,
    height: usize,
    width: usize,
    n: usize,
    centre: std::ops::Range<f64>,
    sigma: std::ops::Range<f64>,
    peak: std::ops::Range<f64>,
) -> Vec<[f64; 6]> {
    let m = height.min(width) as f64;
    (0..n)
        .map(|_| {
            [
                rng.random_range(centre.clone()) * width as f64,
                rng.random_range(centre.clone()) * height as f64,
                rng.random_range(sigma.clone()) * m,
                rng.random_range(sigma.clone()) * m,
                rng.random_range(0.0..std::f64::consts::PI),
                rng.random_range(peak.clone()),
            ]
        })
        .collect()
}

/// `n` wide anisotropic Gaussians with random centre, axes, rotation and peak, max-combined
/// and scaled to a peak of 1.
pub fn gaussians(height: usize, width: usize, n: usize, seed: u64) -> BeliefMap {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let g = random_gaussians(&mut rng, height, width, n.max(1), 0.1..0.9, 0.03..0.12, 0.4..1.0);
    let mut data: Vec<f32> = gaussian_field(height, width, &g).into_iter().map(|v| v as f32).collect();
    let max = data.iter().copied().fold(0.0f32, f32::max).max(1e-12);
    for v in &mut data {
        *v /= max;
    }
    BeliefMap { height, width, data }
}
