// The panel layout of the direct GEMM's operands (A^T and the im2col B): panels of PANEL vec4
// columns (32 values), each panel's Kd rows one after another, so a subgroup streams its panel
// through memory in order. The host reads PANEL from here (unet.rs).
const PANEL: u32 = 8u;

// Element of vec4 column j, row kk, of a panel matrix with kd rows.
fn panel_at(j: u32, kk: u32, kd: u32) -> u32 {
    return (j / PANEL) * kd * PANEL + kk * PANEL + j % PANEL;
}
