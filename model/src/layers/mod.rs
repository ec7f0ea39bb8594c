//! Differentiable building blocks shared by every module of the model.
//!
//! candle's fused `LayerNorm`, `softmax_last_dim` and `rope*` kernels have no backward pass.
//! Linear layers (OpenBLAS GEMMs) and layer norm (a row kernel) carry their own backward
//! passes on the CPU; the rest is composed of basic tensor ops that candle differentiates.
//! Where no gradient is needed (inference, frozen layers) layer norm and softmax take candle's
//! fused kernels.

pub mod adaln;
pub mod attention;
pub mod attention3d;
pub mod blas;
pub mod block3d;
pub mod fast_path;
pub mod fused_linear;
pub mod gelu;
pub mod linear;
pub mod mlp;
pub mod norm;
pub mod tile_gemm;

pub use adaln::{AdaLnFfn, zero_linear};
pub use attention::{merge_heads, scaled_dot_product_attention, split_heads};
pub use attention3d::{Attention3d, KeyValues};
pub use block3d::GeometricBlock;
pub use fused_linear::{linear_gelu, linear_residual};
pub use gelu::gelu_erf;
pub use linear::{Linear, linear, linear_no_bias};
pub use mlp::Mlp;
pub use norm::{LayerNorm, layer_norm};
