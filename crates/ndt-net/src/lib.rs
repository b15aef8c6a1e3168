//! `ndt-net`: the NDT-Transformer network in candle (T-Net, transformer encoder, NetVLADLoupe),
//! official checkpoint import and a CPU-fast fused attention.
