//! Seeds: how one user seed becomes the seeds of maps, shards and kernels, so that a
//! sharded or repeated run reproduces the unsharded one bit for bit.

/// SplitMix64 step: decorrelates the per-map seeds of one run.
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of map `index` of a run seeded with `seed`.
pub fn map_seed(seed: u64, index: usize) -> u64 {
    mix(seed ^ mix(index as u64))
}

/// The 32-bit seed the kernels use for a user seed.
pub fn seed32(seed: u64) -> u32 {
    (seed ^ (seed >> 32)) as u32
}
