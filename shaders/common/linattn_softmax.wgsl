// The workgroup state of both linear-attention kernels (nn_linattn, nn_linattn_sg), dh <= 32:
// each k row's max and 1 / sum of exp over time, and the context matrix.
var<workgroup> kmax: array<f32, 32>;
var<workgroup> kinv: array<f32, 32>;
var<workgroup> ctx: array<f32, 1024>;

// kmax[d] and kinv[d] of k row d (T values from kb + d T of src): softmax over time.
fn k_softmax_stats(kb: u32, d: u32, t: u32) {
    var m = -3.4e38;
    for (var n = 0u; n < t; n++) {
        m = max(m, src[kb + d * t + n]);
    }
    var s = 0.0;
    for (var n = 0u; n < t; n++) {
        s += exp(src[kb + d * t + n] - m);
    }
    kmax[d] = m;
    kinv[d] = 1.0 / s;
}
