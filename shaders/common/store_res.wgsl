// Output `at` = y (+ res[at] where `res_on`): the last step of the GEMM epilogue and of the
// Winograd output transforms. The including shader declares res and dst (f32 arrays).
fn store_y(at: u32, y: f32, res_on: bool) {
    var v = y;
    if res_on {
        v += res[at];
    }
    dst[at] = v;
}
