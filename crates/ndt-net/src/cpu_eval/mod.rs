//! The eval-mode forward on the CPU without candle in the hot loop: packed-weight matrix
//! products with fused epilogues ([`gemm`]), the fused encoder layer ([`encoder`]) and the
//! NetVLAD head ([`vlad`]).

pub(crate) mod encoder;
pub(crate) mod gemm;
pub(crate) mod vlad;
