// The shared output step of the GEMM kernels (nn_linear, nn_gemm, nn_gemm_sg): dst[i] =
// activation(v + bias[m]) + res[i], each part by flag (EPI_BIAS, EPI_MISH / EPI_QUICK_GELU / EPI_GELU,
// EPI_RES). The including shader declares bias, res and dst.
#import activations
#import store_res

fn epilogue(v: f32, m: u32, i: u32, f: u32) {
    var y = v;
    if (f & EPI_BIAS) != 0u {
        y += bias[m];
    }
    store_y(i, activate(y, f), (f & EPI_RES) != 0u);
}
