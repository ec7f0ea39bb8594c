//! Differentiable building blocks shared by every module of the model.
//!
//! candle's fused `LayerNorm`, `softmax_last_dim` and `rope*` kernels have no backward pass, so
//! everything here is composed of basic tensor ops that carry gradients; where no gradient is
//! needed (inference, frozen layers) layer norm, softmax and Florence-2's linears take fused
//! kernels and OpenBLAS instead.

pub mod adaln;
pub mod attention;
pub mod attention3d;
pub mod blas;
pub mod block3d;
pub mod fast_path;
pub mod mlp;
pub mod norm;

pub use adaln::{AdaLnFfn, zero_linear};
pub use attention::{merge_heads, scaled_dot_product_attention, split_heads};
pub use attention3d::{Attention3d, KeyValues};
pub use block3d::GeometricBlock;
pub use mlp::Mlp;
pub use norm::{LayerNorm, layer_norm};
