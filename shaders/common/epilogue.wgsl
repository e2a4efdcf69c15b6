// The shared output step of the GEMM kernels (nn_linear, nn_gemm, nn_gemm_sg): dst[i] =
// activation(v + bias[m]) + res[i], each part by flag (1 bias, 4 mish / 16 quick_gelu / 32 gelu,
// 8 res). The including shader declares bias, res and dst.
#import activations
#import store_res

fn epilogue(v: f32, m: u32, i: u32, f: u32) {
    var y = v;
    if (f & 1u) != 0u {
        y += bias[m];
    }
    store_y(i, activate(y, f), (f & 8u) != 0u);
}
