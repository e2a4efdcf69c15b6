// The output pass of both GroupNorm kernels (nn_groupnorm, nn_groupnorm_rows) for channel c
// of batch element b, whose T values start at `row`: the affine, Mish, + time bias, FiLM and
// + residual of the parameters' flags, for t = t0, t0 + dt, ... (per-channel terms loaded once).
fn groupnorm_channel(b: u32, c: u32, row: u32, t0: u32, dt: u32, mean: f32, rstd: f32) {
    let f = prm.flags;
    let scale = rstd * wt[c];
    let shift = bias[c] - mean * scale;
    var add = 0.0;
    if (f & GN_TIME_BIAS) != 0u {
        add = src2[prm.tb_off + b * prm.tb_sb + c];
    }
    var film_g = 1.0;
    var film_b = 0.0;
    if (f & GN_FILM) != 0u {
        let fo = prm.film_off + b * prm.film_sb;
        film_g = 1.0 + extra[fo + c];
        film_b = extra[fo + prm.c + c];
    }
    // the residual test outside the loop: llvmpipe runs a small `if` under a mask, its
    // per-lane load loop included, even where no lane takes it
    if (f & GN_RES) != 0u {
        for (var tt = t0; tt < prm.t; tt += dt) {
            dst[row + tt] = groupnorm_value(src[row + tt], scale, shift, add, film_g, film_b, f) + res[row + tt];
        }
    } else {
        for (var tt = t0; tt < prm.t; tt += dt) {
            dst[row + tt] = groupnorm_value(src[row + tt], scale, shift, add, film_g, film_b, f);
        }
    }
}

fn groupnorm_value(x: f32, scale: f32, shift: f32, add: f32, film_g: f32, film_b: f32, f: u32) -> f32 {
    var y = x * scale + shift;
    if (f & GN_MISH) != 0u {
        y = mish(y);
    }
    return (y + add) * film_g + film_b;
}
