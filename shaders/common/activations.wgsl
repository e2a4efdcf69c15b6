// Activations of the network kernels.
#import flags

// mish(x) = x tanh(softplus(x)) = x n / (n + 2) with n = e^x (e^x + 2), since tanh(log(1 + e^x))
// = ((1 + e^x)^2 - 1) / ((1 + e^x)^2 + 1): one exp instead of two and a log, and no
// cancellation for very negative x (relative error under 4e-7 over -40..40 in f32). Above 20,
// tanh(softplus(x)) is 1 in f32 (and the clamp keeps n finite in the unused arm).
fn mish(x: f32) -> f32 {
    let e = exp(min(x, 20.0));
    let n = e * (e + 2.0);
    return select(x * n / (n + 2.0), x, x > 20.0);
}

// CLIP's quick_gelu: x sigmoid(1.702 x).
fn quick_gelu(x: f32) -> f32 {
    return x / (1.0 + exp(-1.702 * x));
}

// erf by Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7).
fn erf_approx(x: f32) -> f32 {
    let a = abs(x);
    let t = 1.0 / (1.0 + 0.3275911 * a);
    let p = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))));
    return sign(x) * (1.0 - p * exp(-a * a));
}

// The exact (erf) GELU of PyTorch's default.
fn gelu(x: f32) -> f32 {
    return 0.5 * x * (1.0 + erf_approx(x * 0.70710678118654752));
}

// Epilogue activation by flag bits: EPI_MISH, EPI_QUICK_GELU, EPI_GELU.
fn activate(y: f32, flags: u32) -> f32 {
    if (flags & EPI_MISH) != 0u {
        return mish(y);
    }
    if (flags & EPI_QUICK_GELU) != 0u {
        return quick_gelu(y);
    }
    if (flags & EPI_GELU) != 0u {
        return gelu(y);
    }
    return y;
}
