// Parameters and buffers shared by the visibility kernels (vis_*.wgsl). Every
// kernel of the family uses this one bind group layout (src/kernels/visibility.rs).
//
// Keep in sync with `VisParams` in src/kernels/visibility.rs.
struct VisParams {
    width: u32,       // map columns W
    band_rows: u32,   // rows of the map in this band
    row0: u32,        // first map row of this band
    n_traj: u32,      // K
    n_poses: u32,     // P = total poses over all trajectories
    tiles_x: u32,     // ceil(W / 8)
    tiles_y: u32,     // ceil(band_rows / 8)
    accumulate: u32,  // 1: add into totals / grad (not the first band)
    r_max: f32,
    half_fov: f32,    // radians
    k_r: f32,
    k_theta: f32,
    r_cut: f32,       // cells farther than this from a pose see V_t = 0
    eps_j: f32,       // epsilon of J = sum(B V) / (sum B + eps)
    n_values: u32,    // 2K + 3 sums per tile
    win: u32,         // half width of the gradient window, ceil(r_cut)
    n_chunks: u32,    // partial sums for vis_reduce: ceil(cells of the band / 16384) of vis_sum, or
                      // the tiles of the band where vis_forward_tiles writes them (fwd_sums)
    traj_group: u32,  // grouped: trajectories per vis_forward group (workgroup z)
    grouped: u32,     // 1: vis_forward runs groups and vis_union writes logq
    fwd_sums: u32,    // 1: vis_forward_tiles writes per-tile partial sums (vis_sum does not run)
}

@group(0) @binding(0) var<uniform> params: VisParams;
// poses[P + p] = (x, y, theta, 0) as given; poses[p] = (x, y, cos theta, sin theta), prepared
// by vis_poses so that the hot loops load one vec4 per pose.
@group(0) @binding(1) var<storage, read_write> poses: array<vec4<f32>>;
// traj_off[b] .. traj_off[b + 1] are the poses of trajectory b (K + 1 entries)
@group(0) @binding(2) var<storage, read> traj_off: array<u32>;
// belief of this band, row-major band_rows x W, removed cells already 0
@group(0) @binding(3) var<storage, read> belief: array<f32>;
// bins[tile * K + b] = count; bins[tiles * K + tile * P + traj_off[b] + i] = pose index
@group(0) @binding(4) var<storage, read_write> bins: array<u32>;
// vb[b * cells + cell] = V_b of trajectory b
@group(0) @binding(5) var<storage, read_write> vb: array<f32>;
// logq[cell] = (sum over all poses of log(1 - V_t) = log(1 - V_union), B * (1 - V_union)),
// the second taken as 0 below 1e-30 (logq_entry)
@group(0) @binding(6) var<storage, read_write> logq: array<vec2<f32>>;
// sums[0 .. n_values] = totals; sums[n_values * (1 + chunk) + v] = per-chunk partials
// value v: 2b -> sum B V_b, 2b + 1 -> sum V_b, 2K -> sum B V_u, 2K + 1 -> sum V_u, 2K + 2 -> sum B
@group(0) @binding(7) var<storage, read_write> sums: array<f32>;
// grad[p] = (dJ/dx, dJ/dy, dJ/dtheta, 0)
@group(0) @binding(8) var<storage, read_write> grad: array<vec4<f32>>;
// partial[tile * P + p] = (S + eps) dJ/dpose_p from the cells of tile `tile` of this band,
// for the tiles that list pose p (vis_grad_tiles writes, vis_grad_gather adds up); a
// placeholder of one entry for plans that run the walk kernels
@group(0) @binding(9) var<storage, read_write> partial: array<vec4<f32>>;

// Tiles are 8 cells wide and 16 tall (the host reads these through build.rs's shader
// constants; the tile kernels' written-out rows assume 8 x 16).
const TILE_W: u32 = 8u;
const TILE_H: u32 = 16u;

// Whether tile (tx, ty) of this band lists pose position q: its 8 x 16 cell box lies within
// r_cut.
fn tile_sees(tx: u32, ty: u32, q: vec2<f32>) -> bool {
    let lo = vec2<f32>(f32(tx * TILE_W), f32(params.row0 + ty * TILE_H));
    let hi = lo + vec2<f32>(f32(TILE_W - 1u), f32(TILE_H - 1u));
    let e = q - clamp(q, lo, hi);
    return dot(e, e) <= params.r_cut * params.r_cut;
}

// Cell `li` (row-major, 8 x 8) of the upper (half 0) or lower (half 1) 8 x 8 half of tile
// `wid` in this band: indices and centre. vis_forward's 64 invocations take two cells each,
// 8 rows apart, so that each pose loaded serves two cells.
struct TileCell {
    inside: bool,  // within the band (edge tiles overhang the map)
    tile: u32,
    cell: u32,     // row * W + col within the band
    centre: vec2<f32>,
}

fn tile_cell(wid: vec3<u32>, li: u32, half: u32) -> TileCell {
    let col = wid.x * TILE_W + li % 8u;
    let row = wid.y * TILE_H + half * 8u + li / 8u;
    return TileCell(
        col < params.width && row < params.band_rows,
        wid.y * params.tiles_x + wid.x,
        row * params.width + col,
        vec2<f32>(f32(col), f32(params.row0 + row)),
    );
}

// logq's entry for a cell with log(1 - V_union) = lq and belief b. B (1 - V_union) is taken as 0
// below 1e-30, where it cannot move J's gradient in f32: vis_grad then skips the cell, and
// its arithmetic stays clear of denormal numbers (which CPUs run many times slower).
fn logq_entry(lq: f32, b: f32) -> vec2<f32> {
    let w = b * exp(lq);
    return vec2<f32>(lq, select(w, 0.0, w < 1e-30));
}

// vis_forward's stores for cell t (nothing where t overhangs the band): V_b of trajectory b
// from lb = log(1 - V_b), and logq from lq = log(1 - V_union).
fn put_vb(t: TileCell, b: u32, lb: f32) {
    if t.inside {
        store_vb(t.cell, b, 1.0 - exp(lb));
    }
}

fn put_logq(t: TileCell, lq: f32) {
    if t.inside {
        logq[t.cell] = logq_entry(lq, belief[t.cell]);
    }
}

// V_b of trajectory b at `cell` (row * W + col within the band).
fn store_vb(cell: u32, b: u32, v: f32) {
    vb[b * params.width * params.band_rows + cell] = v;
}

// The column of an 8 x 16 tile that lane li takes in the tile kernels (vis_forward_tiles,
// vis_grad_tiles: workgroup wid = one 8-lane subgroup = one tile), all 16 rows of it.
struct TileColumn {
    tile: u32,
    col: u32,
    row0: u32,  // the tile's first row within the band
    cx: f32,    // centre of the column
    cy0: f32,   // centre of the tile's first row (map rows)
}

fn tile_column(wid: vec3<u32>, li: u32) -> TileColumn {
    let row0 = wid.y * TILE_H;
    let col = wid.x * TILE_W + li;
    return TileColumn(wid.y * params.tiles_x + wid.x, col, row0, f32(col), f32(params.row0 + row0));
}

// Cell (row * W + col within the band) of row r of the column, or -1 where it overhangs the
// band or the map.
fn column_cell(t: TileColumn, r: u32) -> i32 {
    let row = t.row0 + r;
    return select(-1, i32(row * params.width + t.col), t.col < params.width && row < params.band_rows);
}

// The trajectories [x, y) of workgroup layer z of vis_forward and vis_grad_tiles: all of them,
// or group z where the plan runs in trajectory groups (many poses on a CPU adapter, whose
// loops stop after 65535 iterations per invocation).
fn traj_span(z: u32) -> vec2<u32> {
    if params.grouped != 0u {
        let b0 = z * params.traj_group;
        return vec2<u32>(b0, min(b0 + params.traj_group, params.n_traj));
    }
    return vec2<u32>(0u, params.n_traj);
}

// Start of trajectory b's pose list of `tile` in `bins` (its count is bins[tile * K + b]).
fn bin_base(tile: u32, b: u32) -> u32 {
    return params.tiles_x * params.tiles_y * params.n_traj + tile * params.n_poses + traj_off[b];
}

// Adds s / (sum B + eps) into pose p's gradient (onto the previous band's where this is not
// the first band).
fn add_grad(p: u32, s: vec3<f32>) {
    var prev = vec4<f32>(0.0);
    if params.accumulate != 0u {
        prev = grad[p];
    }
    grad[p] = prev + vec4<f32>(s, 0.0) / (sums[2u * params.n_traj + 2u] + params.eps_j);
}
