//! The eval-mode forward on the CPU without candle in the hot loop: packed-weight matrix
//! products with fused epilogues ([`gemm`]) and the fused encoder layer ([`encoder`]).

pub(crate) mod encoder;
pub(crate) mod gemm;
