// GroupNorm (biased variance) with its affine, then Mish, then the epilogues of the UNet's
// blocks: + time bias, FiLM h (1 + gamma) + beta, + residual. One workgroup per (b, group).
// Parameters (common/groupnorm_params.wgsl): flags GN_MISH, GN_TIME_BIAS (+ src2[tb_off + b
// tb_sb + c]), GN_FILM (FiLM from extra[film_off + b film_sb + (c | C + c)]), GN_RES (+ res, same
// shape).
#import groupnorm_params
#import nn_bindings
#import wg_reduce
#import groupnorm_out

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let c_all = prm.c;
    let t = prm.t;
    let cg = c_all / prm.groups;
    let g = wg.x;
    let b = wg.y;
    let n = cg * t;
    let base = (b * c_all + g * cg) * t;
    var s = 0.0;
    for (var i = lid; i < n; i += 64u) {
        s += src[base + i];
    }
    let mean = wg_sum(s, lid) / f32(n);
    var q = 0.0;
    for (var i = lid; i < n; i += 64u) {
        let d = src[base + i] - mean;
        q += d * d;
    }
    let rstd = inverseSqrt(wg_sum(q, lid) / f32(n) + prm.eps);
    for (var cl = 0u; cl < cg; cl++) {
        groupnorm_channel(b, g * cg + cl, base + cl * t, lid, 64u, mean, rstd);
    }
}
