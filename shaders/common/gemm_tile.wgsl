// A 32 x 32 output tile of C = A B with A (M x Kd) and B (Kd x N), 64 invocations of 4 x 4
// outputs each, Kd walked in chunks of 16 staged in workgroup memory. The including kernel
// defines load_a(m, kk), load_b(kk, n) (zero outside) and store(m, n, value).
const TM: u32 = 32u;
const TN: u32 = 32u;
const TK: u32 = 16u;

var<workgroup> tile_a: array<vec4<f32>, 128>; // [kk][m / 4]
var<workgroup> tile_b: array<vec4<f32>, 128>; // [kk][n / 4]

fn gemm_tile(m_count: u32, n_count: u32, kd: u32, wg: vec3<u32>, lid: u32) {
    let m0 = wg.y * TM;
    let n0 = wg.x * TN;
    let tx = lid % 8u;
    let ty = lid / 8u;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var k0 = 0u; k0 < kd; k0 += TK) {
        // A: 32 x 16 values, contiguous in kk for one m (weights are row-major)
        for (var e = 0u; e < 8u; e++) {
            let idx = lid + 64u * e;
            let m = idx / TK;
            let kk = idx % TK;
            tile_a[kk * 8u + m / 4u][m % 4u] = load_a(m0 + m, k0 + kk);
        }
        // B: 16 x 32 values, contiguous in n
        for (var e = 0u; e < 8u; e++) {
            let idx = lid + 64u * e;
            let kk = idx / TN;
            let n = idx % TN;
            tile_b[kk * 8u + n / 4u][n % 4u] = load_b(k0 + kk, n0 + n);
        }
        workgroupBarrier();
        for (var kk = 0u; kk < TK; kk++) {
            let a = tile_a[kk * 8u + ty];
            let b = tile_b[kk * 8u + tx];
            acc0 = fma(vec4<f32>(a.x), b, acc0);
            acc1 = fma(vec4<f32>(a.y), b, acc1);
            acc2 = fma(vec4<f32>(a.z), b, acc2);
            acc3 = fma(vec4<f32>(a.w), b, acc3);
        }
        workgroupBarrier();
    }
    let mb = m0 + ty * 4u;
    let nb = n0 + tx * 4u;
    let rows = array<vec4<f32>, 4>(acc0, acc1, acc2, acc3);
    for (var i = 0u; i < 4u; i++) {
        let m = mb + i;
        if m < m_count {
            for (var j = 0u; j < 4u; j++) {
                let n = nb + j;
                if n < n_count {
                    store(m, n, rows[i][j]);
                }
            }
        }
    }
}
