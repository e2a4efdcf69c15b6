//! Integer-hash noise for the procedural world. Only integer arithmetic and correctly
//! rounded f32 `+ - * /`, `floor` and `sqrt` are used, so every machine computes the same
//! bits (no platform `sin`/`exp`, no fused multiply-add).

/// lowbias32 (Chris Wellons): a fast 32-bit integer hash with good avalanche.
#[inline]
pub fn hash(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

/// Hash of a lattice point under a seed.
#[inline]
pub fn hash2(ix: i32, iy: i32, seed: u32) -> u32 {
    hash((ix as u32).wrapping_mul(0x9e37_79b1) ^ hash((iy as u32) ^ seed.wrapping_mul(0x85eb_ca77)))
}

/// The top 24 bits of a hash as a float in [0, 1).
#[inline]
pub fn unit(h: u32) -> f32 {
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Per-pixel white noise in [-1, 1).
#[inline]
pub fn white(ix: i32, iy: i32, seed: u32) -> f32 {
    unit(hash2(ix, iy, seed)) * 2.0 - 1.0
}

#[inline]
fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

#[inline]
pub fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

/// Value noise on the unit lattice, smoothstep-interpolated, in [0, 1).
pub fn value(x: f32, y: f32, seed: u32) -> f32 {
    let fx = x.floor();
    let fy = y.floor();
    let (ix, iy) = (fx as i32, fy as i32);
    let (sx, sy) = (smooth(x - fx), smooth(y - fy));
    let a = unit(hash2(ix, iy, seed));
    let b = unit(hash2(ix.wrapping_add(1), iy, seed));
    let c = unit(hash2(ix, iy.wrapping_add(1), seed));
    let d = unit(hash2(ix.wrapping_add(1), iy.wrapping_add(1), seed));
    lerp(lerp(a, b, sx), lerp(c, d, sx), sy)
}

/// Fractal sum of `octaves` value-noise layers (lacunarity 2, gain 0.5), normalised to [0, 1).
pub fn fbm(x: f32, y: f32, octaves: u32, seed: u32) -> f32 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0f32, 1.0f32, 0.0f32, 1.0f32);
    for o in 0..octaves {
        sum += amp * value(x * f, y * f, seed.wrapping_add(o.wrapping_mul(0x632b_e5ab)));
        norm += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / norm
}

/// Cellular noise: the distance from (x, y) to the nearest jittered feature point of the
/// unit lattice, and that point's hash.
pub fn worley(x: f32, y: f32, seed: u32) -> (f32, u32) {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i32, fy as i32);
    let mut best = f32::INFINITY;
    let mut best_h = 0;
    for dy in -1..=1 {
        for dx in -1..=1 {
            let h = hash2(ix.wrapping_add(dx), iy.wrapping_add(dy), seed);
            let px = fx + dx as f32 + unit(h);
            let py = fy + dy as f32 + unit(hash(h));
            let d = (px - x) * (px - x) + (py - y) * (py - y);
            if d < best {
                best = d;
                best_h = h;
            }
        }
    }
    (best.sqrt(), best_h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_ranges_and_continuity() {
        for i in 0..2000 {
            let x = i as f32 * 0.173 - 50.0;
            let y = i as f32 * 0.071 + 3.0;
            let v = value(x, y, 7);
            assert!((0.0..1.0).contains(&v), "value {v}");
            let f = fbm(x, y, 4, 9);
            assert!((0.0..1.0).contains(&f), "fbm {f}");
            // Continuous: a tiny step moves the value only a little.
            assert!((value(x + 1e-3, y, 7) - v).abs() < 0.01);
            let (d, _) = worley(x, y, 3);
            assert!(d < 1.5, "worley {d}");
        }
        // Different seeds give different fields.
        let same = (0..100).filter(|&i| value(i as f32 * 0.37, 0.5, 1) == value(i as f32 * 0.37, 0.5, 2)).count();
        assert!(same < 5);
    }
}
