//! Differentiable building blocks shared by every module of the model.
//!
//! candle's fused `LayerNorm`, `softmax_last_dim` and `rope*` kernels have no backward pass, so
//! everything here is composed of basic tensor ops that carry gradients.

pub mod attention;
pub mod mlp;
pub mod norm;

pub use attention::{merge_heads, scaled_dot_product_attention, split_heads};
pub use mlp::Mlp;
pub use norm::{LayerNorm, layer_norm};
