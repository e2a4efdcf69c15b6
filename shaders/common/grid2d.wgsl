// Invocations numbered over a 2-D grid of workgroups, (wg.y nwg.x + wg.x) WG + local index, so
// a kernel can take more than the 65535 workgroups of one dimension (Kernel::grid in src/kernels/nn/mod.rs).

// invocations per workgroup (the host sizes its grids by it)
const WG: u32 = 64u;

fn grid_id(wg: vec3<u32>, nwg: vec3<u32>, li: u32) -> u32 {
    return (wg.y * nwg.x + wg.x) * WG + li;
}
