// The flag bits and modes of the network kernels' parameters (build.rs exports them to Rust
// as gpu::shaders::consts::flags).

// epilogues of the GEMMs (epilogue.wgsl, nn_linear, the Winograd output transforms)
const EPI_BIAS: u32 = 1u;
// nn_linear: Mish on the input
const EPI_MISH_IN: u32 = 2u;
const EPI_MISH: u32 = 4u;
const EPI_RES: u32 = 8u;
const EPI_QUICK_GELU: u32 = 16u;
const EPI_GELU: u32 = 32u;

// nn_conv1d
const CONV_BIAS: u32 = 1u;
const CONV_RES: u32 = 2u;
const CONV_TRANSPOSED: u32 = 4u;

// GroupNorm (groupnorm_out.wgsl)
const GN_MISH: u32 = 1u;
const GN_TIME_BIAS: u32 = 2u;
const GN_FILM: u32 = 4u;
const GN_RES: u32 = 8u;

// im2col modes (nn_im2col; IM2COL_CONV_QUADS runs as nn_im2col_conv)
const IM2COL_CONV: u32 = 0u;
const IM2COL_LINEAR: u32 = 1u;
const IM2COL_CONV2D: u32 = 2u;
const IM2COL_PATCHES: u32 = 3u;
const IM2COL_CONV_QUADS: u32 = 4u;

// nn_embed modes
const EMBED_VISION: u32 = 0u;
const EMBED_TEXT: u32 = 1u;
