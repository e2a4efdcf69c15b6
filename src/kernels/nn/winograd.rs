//! Winograd F(4, 5) and F(3, 5) for the UNet's block convolutions (Conv1d, K 5, stride 1, pad
//! 2) on the direct GEMM path: each output tile of m steps is A^T [(G g) . (B^T d)] over the
//! m + 4 inputs d = x[m t - 2 .. m t + m + 2] of its channel, so a convolution becomes m + 4
//! GEMMs (one per point of the transform) of Cout x Cin x tiles: F(4, 5) does 8 multiply-adds
//! per 4 outputs and input channel instead of 20 (2.5x fewer), F(3, 5) 7 per 3 (2.1x). The
//! tile columns of each point pad to a 32-column panel, so short levels pick the tile that fills
//! panels best ([`choose`]).
//!
//! The matrices are the Toom-Cook ones (Lavin & Gray, "Fast Algorithms for Convolutional Neural
//! Networks", 2016) at the points 0, 1, -1, 2, -2, 1/2, -1/2 (F(4, 5); F(3, 5) without -1/2)
//! and infinity: G and A^T are the Vandermonde rows of the points, B^T the transposed inverse of
//! the square Vandermonde matrix. shaders/nn_wino_in.wgsl / nn_wino3_in.wgsl (B^T) and
//! nn_wino_out.wgsl / nn_wino3_out.wgsl (A^T) spell them out by hand; this module is their CPU
//! twin and transforms the weights at upload. In f32 either transform adds an error of about
//! 6-7e-6 on a 512-channel convolution of unit inputs (the direct sum's is about 1e-6), well
//! inside the 1e-4 the network is held to.

/// Taps of the filter.
pub const R: usize = 5;

/// The finite points of each tile (the last point is infinity). G and A^T are their
/// Vandermonde rows: G[p][j] = a_p^j, A^T[i][p] = a_p^i (exact in f64 for these points), and
/// at infinity only the last tap / the last output.
const POINTS4: [f64; 7] = [0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5];
const POINTS3: [f64; 6] = [0.0, 1.0, -1.0, 2.0, -2.0, 0.5];

/// F(4, 5)'s input transform B^T.
const BT4: [[f64; 8]; 8] = [
    [1.0, 0.0, -21.0 / 4.0, 0.0, 21.0 / 4.0, 0.0, -1.0, 0.0],
    [0.0, -2.0 / 9.0, -2.0 / 9.0, 17.0 / 18.0, 17.0 / 18.0, -2.0 / 9.0, -2.0 / 9.0, 0.0],
    [0.0, 2.0 / 9.0, -2.0 / 9.0, -17.0 / 18.0, 17.0 / 18.0, 2.0 / 9.0, -2.0 / 9.0, 0.0],
    [0.0, 1.0 / 180.0, 1.0 / 360.0, -1.0 / 36.0, -1.0 / 72.0, 1.0 / 45.0, 1.0 / 90.0, 0.0],
    [0.0, -1.0 / 180.0, 1.0 / 360.0, 1.0 / 36.0, -1.0 / 72.0, -1.0 / 45.0, 1.0 / 90.0, 0.0],
    [0.0, 64.0 / 45.0, 128.0 / 45.0, -16.0 / 9.0, -32.0 / 9.0, 16.0 / 45.0, 32.0 / 45.0, 0.0],
    [0.0, -64.0 / 45.0, 128.0 / 45.0, 16.0 / 9.0, -32.0 / 9.0, -16.0 / 45.0, 32.0 / 45.0, 0.0],
    [0.0, -1.0, 0.0, 21.0 / 4.0, 0.0, -21.0 / 4.0, 0.0, 1.0],
];

/// F(3, 5)'s input transform B^T.
const BT3: [[f64; 7]; 7] = [
    [1.0, -2.0, -5.0 / 4.0, 5.0 / 2.0, 1.0 / 4.0, -1.0 / 2.0, 0.0],
    [0.0, -2.0 / 3.0, 2.0 / 3.0, 3.0 / 2.0, -1.0 / 6.0, -1.0 / 3.0, 0.0],
    [0.0, -2.0 / 9.0, 2.0 / 3.0, -7.0 / 18.0, -1.0 / 6.0, 1.0 / 9.0, 0.0],
    [0.0, 1.0 / 36.0, -1.0 / 24.0, -1.0 / 18.0, 1.0 / 24.0, 1.0 / 36.0, 0.0],
    [0.0, 1.0 / 60.0, -1.0 / 24.0, 0.0, 1.0 / 24.0, -1.0 / 60.0, 0.0],
    [0.0, 128.0 / 45.0, 0.0, -32.0 / 9.0, 0.0, 32.0 / 45.0, 0.0],
    [0.0, -2.0, 4.0, 5.0 / 2.0, -5.0, -1.0 / 2.0, 1.0],
];

/// The two tiles: F(m, 5) for m = 4 and 3.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tile {
    F4,
    F3,
}

impl Tile {
    /// Outputs per tile.
    pub fn m(self) -> usize {
        match self {
            Tile::F4 => 4,
            Tile::F3 => 3,
        }
    }

    /// Points of the transform (inputs per tile, GEMMs per convolution).
    pub fn points(self) -> usize {
        self.m() + R - 1
    }

    fn finite(self) -> &'static [f64] {
        match self {
            Tile::F4 => &POINTS4,
            Tile::F3 => &POINTS3,
        }
    }

    /// G[p][j].
    pub fn g(self, p: usize, j: usize) -> f64 {
        self.finite().get(p).map_or((j == R - 1) as u8 as f64, |a| a.powi(j as i32))
    }

    /// A^T[i][p].
    pub fn at(self, i: usize, p: usize) -> f64 {
        self.finite().get(p).map_or((i == self.m() - 1) as u8 as f64, |a| a.powi(i as i32))
    }

    /// B^T[p][j].
    pub fn bt(self, p: usize, j: usize) -> f64 {
        match self {
            Tile::F4 => BT4[p][j],
            Tile::F3 => BT3[p][j],
        }
    }

    /// Tiles over `t` steps of one batch element.
    pub fn tiles(self, t: usize) -> usize {
        t.div_ceil(self.m())
    }

    /// Lane work of the convolution's GEMMs over a batch of `batch` x `t` steps: points x tile
    /// columns padded to a 32-column panel (the GEMM runs a panel's 8 lanes whether or not
    /// their columns exist), per input and output channel.
    pub fn work(self, batch: usize, t: usize) -> usize {
        self.points() * panel(batch * self.tiles(t))
    }

    /// The name suffix of this tile's transformed filters on the GPU.
    pub fn suffix(self) -> &'static str {
        match self {
            Tile::F4 => "#wino4",
            Tile::F3 => "#wino3",
        }
    }
}

fn panel(n: usize) -> usize {
    n.div_ceil(32) * 32
}

/// The tile with less GEMM lane work over `t` steps of a batch of `batch` (F(4, 5) on ties).
pub fn best(batch: usize, t: usize) -> Tile {
    if Tile::F3.work(batch, t) < Tile::F4.work(batch, t) {
        Tile::F3
    } else {
        Tile::F4
    }
}

/// The tile a block convolution over `t` steps of a batch of `batch` runs by, if Winograd pays
/// there: the best tile's lane work is at most 3/4 of the direct im2col GEMM's (5 rows a
/// channel, columns padded alike), the rest left for the two transform passes. Small batches
/// of short sequences pad their few tile columns to a whole panel 7 or 8 times over and keep
/// the direct GEMM (K = 1 at T = 18: 224 against 160).
pub fn choose(batch: usize, t: usize) -> Option<Tile> {
    let tile = best(batch, t);
    (4 * tile.work(batch, t) <= 3 * R * panel(batch * t)).then_some(tile)
}

/// Input steps before a tile's first output (the convolution's pad).
pub const PAD: usize = (R - 1) / 2;

/// The transformed filters of `tile`: U_p[o][c] = sum_j G[p][j] w[o][c][j] for a Conv1d
/// weight (Cout, Cin, 5); returns the matrices (Cout x Cin, row-major) of the points one after
/// another.
pub fn filter(tile: Tile, w: &[f32], cout: usize, cin: usize) -> Vec<f32> {
    assert_eq!(w.len(), cout * cin * R, "a Winograd F(m, 5) filter has 5 taps");
    let mut u = vec![0f32; tile.points() * cout * cin];
    for p in 0..tile.points() {
        for oc in 0..cout * cin {
            let taps = &w[oc * R..(oc + 1) * R];
            u[p * cout * cin + oc] = (0..R).map(|j| tile.g(p, j) * taps[j] as f64).sum::<f64>() as f32;
        }
    }
    u
}

/// CPU twin of nn_wino_in (F4) and nn_wino3_in (F3): the transformed inputs V[p][c][n]
/// (row-major, points x cin x ncols) of channels-first x (B, Cin, T), column n = b tiles(T) +
/// tile, zeros outside 0..T.
pub fn input(tile: Tile, x: &[f32], b: usize, cin: usize, t: usize) -> Vec<f32> {
    let (m, np) = (tile.m(), tile.points());
    let tb = tile.tiles(t);
    let ncols = b * tb;
    let mut v = vec![0f32; np * cin * ncols];
    for bi in 0..b {
        for c in 0..cin {
            let row = &x[(bi * cin + c) * t..(bi * cin + c + 1) * t];
            for k in 0..tb {
                let d: Vec<f64> = (0..np)
                    .map(|j| {
                        let s = (m * k + j) as isize - PAD as isize;
                        if s >= 0 && (s as usize) < t {
                            row[s as usize] as f64
                        } else {
                            0.0
                        }
                    })
                    .collect();
                for p in 0..np {
                    let val: f64 = (0..np).map(|j| tile.bt(p, j) * d[j]).sum();
                    v[(p * cin + c) * ncols + bi * tb + k] = val as f32;
                }
            }
        }
    }
    v
}

/// CPU twin of nn_wino_out (F4) and nn_wino3_out (F3): y (B, Cout, T) channels-first from the
/// GEMM products prod[(o points + p) nc4 + n] (nc4: ncols rounded up to a multiple of 4), plus
/// bias[o].
pub fn output(tile: Tile, prod: &[f32], b: usize, cout: usize, t: usize, bias: Option<&[f32]>) -> Vec<f32> {
    let (m, np) = (tile.m(), tile.points());
    let tb = tile.tiles(t);
    let ncols = b * tb;
    let nc4 = ncols.div_ceil(4) * 4;
    let mut y = vec![0f32; b * cout * t];
    for o in 0..cout {
        for n in 0..ncols {
            let (bi, k) = (n / tb, n % tb);
            for i in 0..m {
                let s = m * k + i;
                if s < t {
                    let v: f64 = (0..np).map(|p| tile.at(i, p) * prod[(o * np + p) * nc4 + n] as f64).sum();
                    y[(bi * cout + o) * t + s] = (v + bias.map_or(0.0, |bv| bv[o] as f64)) as f32;
                }
            }
        }
    }
    y
}

/// The whole convolution through the twins (tests): y = conv1d(x, w, pad 2) + bias.
#[allow(clippy::too_many_arguments)]
pub fn conv(
    tile: Tile,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    b: usize,
    cin: usize,
    cout: usize,
    t: usize,
) -> Vec<f32> {
    let np = tile.points();
    let ncols = b * tile.tiles(t);
    let nc4 = ncols.div_ceil(4) * 4;
    let u = filter(tile, w, cout, cin);
    let v = input(tile, x, b, cin, t);
    let mut prod = vec![0f32; cout * nc4 * np];
    for p in 0..np {
        for o in 0..cout {
            for n in 0..ncols {
                let s: f64 =
                    (0..cin).map(|c| u[(p * cout + o) * cin + c] as f64 * v[(p * cin + c) * ncols + n] as f64).sum();
                prod[(o * np + p) * nc4 + n] = s as f32;
            }
        }
    }
    output(tile, &prod, b, cout, t, bias)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A^T [(G g) . (B^T d)] is the correlation sum_j g_j d_(i+j), exactly up to f64
    /// rounding, for random g and d: each tile's three matrices belong together.
    #[test]
    fn the_transform_is_a_correlation() {
        let mut s = 0x9e3779b97f4a7c15u64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for tile in [Tile::F4, Tile::F3] {
            let np = tile.points();
            for _ in 0..20 {
                let g: Vec<f64> = (0..R).map(|_| rnd()).collect();
                let d: Vec<f64> = (0..np).map(|_| rnd()).collect();
                let gg: Vec<f64> = (0..np).map(|p| (0..R).map(|j| tile.g(p, j) * g[j]).sum()).collect();
                let bd: Vec<f64> = (0..np).map(|p| (0..np).map(|j| tile.bt(p, j) * d[j]).sum()).collect();
                for i in 0..tile.m() {
                    let y: f64 = (0..np).map(|p| tile.at(i, p) * gg[p] * bd[p]).sum();
                    let want: f64 = (0..R).map(|j| g[j] * d[i + j]).sum();
                    assert!((y - want).abs() < 1e-12, "{tile:?} output {i}: {y} against {want}");
                }
            }
        }
    }

    #[test]
    fn the_tile_that_fills_panels_best_is_chosen_where_it_pays() {
        // K = 5, horizon 144: F(4, 5) on the long levels, F(3, 5) on the short ones
        assert_eq!([144, 72, 36, 18].map(|t| choose(5, t)), [Tile::F4, Tile::F4, Tile::F3, Tile::F3].map(Some));
        assert_eq!(choose(16, 8), Some(Tile::F4));
        assert_eq!(choose(1, 144), Some(Tile::F3));
        assert_eq!(choose(3, 16), Some(Tile::F3));
        // a few tile columns fill a whole panel 7 or 8 times over
        assert!(choose(1, 18).is_none() && choose(1, 8).is_none() && choose(3, 8).is_none());
    }

    /// The twins' convolution against the direct sum, at lengths that leave partial tiles.
    #[test]
    fn twin_convolution_matches_the_direct_sum() {
        let (b, cin, cout) = (2, 3, 2);
        for (tile, t) in [Tile::F4, Tile::F3].into_iter().flat_map(|k| [1, 2, 3, 4, 5, 9].map(|t| (k, t))) {
            let x: Vec<f32> = (0..b * cin * t).map(|i| ((i * 37 % 11) as f32 - 5.0) / 4.0).collect();
            let w: Vec<f32> = (0..cout * cin * R).map(|i| ((i * 13 % 7) as f32 - 3.0) / 5.0).collect();
            let bias = [0.25f32, -0.5];
            let y = conv(tile, &x, &w, Some(&bias), b, cin, cout, t);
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
                            "{tile:?} T {t} y[{bi},{o},{s}]: {got} vs {want}"
                        );
                    }
                }
            }
        }
    }
}
