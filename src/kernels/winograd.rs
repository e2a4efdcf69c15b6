//! Winograd F(4, 5) for the UNet's block convolutions (Conv1d, K 5, stride 1, pad 2) on the
//! direct GEMM path: each output tile of 4 steps is A^T [(G g) . (B^T d)] over the 8 inputs
//! d = x[4 t - 2 .. 4 t + 6] of its channel, so a convolution becomes 8 GEMMs (one per point of
//! the transform) of Cout x Cin x tiles: 8 multiply-adds per 4 outputs and input channel instead
//! of 20, 2.5x fewer (less at small T, where the tile count pads to a quad of 32 columns).
//!
//! The matrices are the Toom-Cook ones at the points 0, 1, -1, 2, -2, 1/2, -1/2 and infinity
//! (Lavin & Gray, "Fast Algorithms for Convolutional Neural Networks", 2016): G and A^T are
//! the Vandermonde rows of the points, B^T the transposed inverse of the 8 x 8 Vandermonde
//! matrix. shaders/nn_wino_in.wgsl (B^T) and nn_wino_out.wgsl (A^T) spell them out by hand;
//! this module is their CPU twin and transforms the weights at upload. In f32 the transform
//! adds an error of about 7e-6 on a 512-channel convolution of unit inputs (the direct sum's is
//! about 1e-6), well inside the 1e-4 the network is held to.

/// Outputs per tile, taps, and points of the transform (inputs per tile).
pub const M: usize = 4;
pub const R: usize = 5;
pub const N: usize = M + R - 1;

/// The filter transform: row p of G holds the powers a_p^j of point p (row 7, infinity: the
/// last tap).
pub const G: [[f64; R]; N] = [
    [1.0, 0.0, 0.0, 0.0, 0.0],
    [1.0, 1.0, 1.0, 1.0, 1.0],
    [1.0, -1.0, 1.0, -1.0, 1.0],
    [1.0, 2.0, 4.0, 8.0, 16.0],
    [1.0, -2.0, 4.0, -8.0, 16.0],
    [1.0, 0.5, 0.25, 0.125, 0.0625],
    [1.0, -0.5, 0.25, -0.125, 0.0625],
    [0.0, 0.0, 0.0, 0.0, 1.0],
];

/// The output transform: A^T[i][p] = a_p^i (infinity: 1 in the last row only).
pub const AT: [[f64; N]; M] = [
    [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
    [0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5, 0.0],
    [0.0, 1.0, 1.0, 4.0, 4.0, 0.25, 0.25, 0.0],
    [0.0, 1.0, -1.0, 8.0, -8.0, 0.125, -0.125, 1.0],
];

/// The input transform B^T.
pub const BT: [[f64; N]; N] = [
    [1.0, 0.0, -21.0 / 4.0, 0.0, 21.0 / 4.0, 0.0, -1.0, 0.0],
    [0.0, -2.0 / 9.0, -2.0 / 9.0, 17.0 / 18.0, 17.0 / 18.0, -2.0 / 9.0, -2.0 / 9.0, 0.0],
    [0.0, 2.0 / 9.0, -2.0 / 9.0, -17.0 / 18.0, 17.0 / 18.0, 2.0 / 9.0, -2.0 / 9.0, 0.0],
    [0.0, 1.0 / 180.0, 1.0 / 360.0, -1.0 / 36.0, -1.0 / 72.0, 1.0 / 45.0, 1.0 / 90.0, 0.0],
    [0.0, -1.0 / 180.0, 1.0 / 360.0, 1.0 / 36.0, -1.0 / 72.0, -1.0 / 45.0, 1.0 / 90.0, 0.0],
    [0.0, 64.0 / 45.0, 128.0 / 45.0, -16.0 / 9.0, -32.0 / 9.0, 16.0 / 45.0, 32.0 / 45.0, 0.0],
    [0.0, -64.0 / 45.0, 128.0 / 45.0, 16.0 / 9.0, -32.0 / 9.0, -16.0 / 45.0, 32.0 / 45.0, 0.0],
    [0.0, -1.0, 0.0, 21.0 / 4.0, 0.0, -21.0 / 4.0, 0.0, 1.0],
];

/// Input steps before a tile's first output (the convolution's pad).
pub const PAD: usize = (R - 1) / 2;

/// Tiles of 4 outputs over `t` steps of one batch element.
pub fn tiles(t: usize) -> usize {
    t.div_ceil(M)
}

/// Whether a block convolution over `t` steps of a batch of `batch` pays by Winograd: the lane
/// work of its 8 GEMMs (tile columns padded to a 32-column panel) is at most 3/4 of the direct
/// im2col GEMM's (5 rows a channel, columns padded alike), the rest left for the two transform
/// passes. Small batches of short sequences pad their few tile columns to a whole panel 8
/// times over and keep the direct GEMM (K = 1 at T = 18: 256 against 160).
pub fn pays(batch: usize, t: usize) -> bool {
    let panel = |n: usize| n.div_ceil(32) * 32;
    4 * N * panel(batch * tiles(t)) <= 3 * R * panel(batch * t)
}

/// The transformed filter of point p: U_p[o][c] = sum_j G[p][j] w[o][c][j] for a Conv1d
/// weight (Cout, Cin, 5); returns the 8 matrices (Cout x Cin, row-major) one after another.
pub fn filter(w: &[f32], cout: usize, cin: usize) -> Vec<f32> {
    assert_eq!(w.len(), cout * cin * R, "a Winograd F(4, 5) filter has 5 taps");
    let mut u = vec![0f32; N * cout * cin];
    for p in 0..N {
        for oc in 0..cout * cin {
            let taps = &w[oc * R..(oc + 1) * R];
            u[p * cout * cin + oc] = G[p].iter().zip(taps).map(|(g, &v)| g * v as f64).sum::<f64>() as f32;
        }
    }
    u
}

/// CPU twin of nn_wino_in: the transformed inputs V[p][c][n] (row-major, 8 x cin x ncols) of
/// channels-first x (B, Cin, T), column n = b tiles(T) + tile, zeros outside 0..T.
pub fn input(x: &[f32], b: usize, cin: usize, t: usize) -> Vec<f32> {
    let tb = tiles(t);
    let ncols = b * tb;
    let mut v = vec![0f32; N * cin * ncols];
    for bi in 0..b {
        for c in 0..cin {
            let row = &x[(bi * cin + c) * t..(bi * cin + c + 1) * t];
            for tile in 0..tb {
                let d: Vec<f64> = (0..N)
                    .map(|j| {
                        let s = (M * tile + j) as isize - PAD as isize;
                        if s >= 0 && (s as usize) < t {
                            row[s as usize] as f64
                        } else {
                            0.0
                        }
                    })
                    .collect();
                for (p, bt) in BT.iter().enumerate() {
                    let val: f64 = bt.iter().zip(&d).map(|(a, b)| a * b).sum();
                    v[(p * cin + c) * ncols + bi * tb + tile] = val as f32;
                }
            }
        }
    }
    v
}

/// CPU twin of nn_wino_out: y (B, Cout, T) channels-first from the GEMM products
/// prod[(o 8 + p) nc4 + n] (nc4: ncols rounded up to a multiple of 4), plus bias[o].
pub fn output(prod: &[f32], b: usize, cout: usize, t: usize, bias: Option<&[f32]>) -> Vec<f32> {
    let tb = tiles(t);
    let ncols = b * tb;
    let nc4 = ncols.div_ceil(4) * 4;
    let mut y = vec![0f32; b * cout * t];
    for o in 0..cout {
        for n in 0..ncols {
            let (bi, tile) = (n / tb, n % tb);
            for (i, at) in AT.iter().enumerate() {
                let s = M * tile + i;
                if s < t {
                    let v: f64 = (0..N).map(|p| at[p] * prod[(o * N + p) * nc4 + n] as f64).sum();
                    y[(bi * cout + o) * t + s] = (v + bias.map_or(0.0, |bv| bv[o] as f64)) as f32;
                }
            }
        }
    }
    y
}

/// The whole convolution through the twins (tests): y = conv1d(x, w, pad 2) + bias.
pub fn conv(x: &[f32], w: &[f32], bias: Option<&[f32]>, b: usize, cin: usize, cout: usize, t: usize) -> Vec<f32> {
    let ncols = b * tiles(t);
    let nc4 = ncols.div_ceil(4) * 4;
    let u = filter(w, cout, cin);
    let v = input(x, b, cin, t);
    let mut prod = vec![0f32; cout * nc4 * N];
    for p in 0..N {
        for o in 0..cout {
            for n in 0..ncols {
                let s: f64 =
                    (0..cin).map(|c| u[(p * cout + o) * cin + c] as f64 * v[(p * cin + c) * ncols + n] as f64).sum();
                prod[(o * N + p) * nc4 + n] = s as f32;
            }
        }
    }
    output(&prod, b, cout, t, bias)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A^T [(G g) . (B^T d)] is the correlation sum_j g_j d_(i+j), exactly up to f64
    /// rounding, for random g and d: the three matrices belong together.
    #[test]
    fn the_transform_is_a_correlation() {
        let mut s = 0x9e3779b97f4a7c15u64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for _ in 0..20 {
            let g: Vec<f64> = (0..R).map(|_| rnd()).collect();
            let d: Vec<f64> = (0..N).map(|_| rnd()).collect();
            let gg: Vec<f64> = G.iter().map(|r| r.iter().zip(&g).map(|(a, b)| a * b).sum()).collect();
            let bd: Vec<f64> = BT.iter().map(|r| r.iter().zip(&d).map(|(a, b)| a * b).sum()).collect();
            for i in 0..M {
                let y: f64 = (0..N).map(|p| AT[i][p] * gg[p] * bd[p]).sum();
                let want: f64 = (0..R).map(|j| g[j] * d[i + j]).sum();
                assert!((y - want).abs() < 1e-12, "output {i}: {y} against {want}");
            }
        }
    }

    #[test]
    fn winograd_pays_where_the_tile_columns_fill_panels() {
        assert!(pays(5, 18) && pays(5, 144) && pays(16, 8) && pays(1, 144));
        assert!(!pays(1, 18) && !pays(1, 8) && !pays(3, 16));
    }

    /// The twins' convolution against the direct sum, at lengths that leave partial tiles.
    #[test]
    fn twin_convolution_matches_the_direct_sum() {
        let (b, cin, cout) = (2, 3, 2);
        for t in [1, 2, 3, 4, 5, 9] {
            let x: Vec<f32> = (0..b * cin * t).map(|i| ((i * 37 % 11) as f32 - 5.0) / 4.0).collect();
            let w: Vec<f32> = (0..cout * cin * R).map(|i| ((i * 13 % 7) as f32 - 3.0) / 5.0).collect();
            let bias = [0.25f32, -0.5];
            let y = conv(&x, &w, Some(&bias), b, cin, cout, t);
            for bi in 0..b {
                for o in 0..cout {
                    for s in 0..t {
                        let mut want = bias[o] as f64;
                        for c in 0..cin {
                            for j in 0..R {
                                let k = s as isize + j as isize - PAD as isize;
                                if k >= 0 && (k as usize) < t {
                                    want += w[(o * cin + c) * R + j] as f64 * x[(bi * cin + c) * t + k as usize] as f64;
                                }
                            }
                        }
                        let got = y[(bi * cout + o) * t + s] as f64;
                        assert!(
                            (got - want).abs() < 1e-5 + 1e-5 * want.abs(),
                            "T {t} y[{bi},{o},{s}]: {got} vs {want}"
                        );
                    }
                }
            }
        }
    }
}
