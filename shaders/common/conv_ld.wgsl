// Input step s of the row starting at `row` of a convolution's src (`first`) or src2; 0
// outside 0..t. The index is clamped instead of branched on, so the load is always in bounds.
// Callers pass `first` as a literal, so each inlined copy reads one buffer (llvmpipe runs a
// small `if` under a mask, both sides' loads included). The including shader declares src and
// src2.
fn ld(first: bool, row: u32, s: i32, t: u32) -> f32 {
    let at = row + u32(clamp(s, 0, i32(t) - 1));
    var v: f32;
    if first {
        v = src[at];
    } else {
        v = src2[at];
    }
    return select(0.0, v, s >= 0 && s < i32(t));
}
