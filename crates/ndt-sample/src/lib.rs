//! `ndt-sample`: the spatially distributed sampling filter G of NDT-Transformer (paper eq. 3).
//!
//! Turns a cloud into exactly `k` NDT cells: voxel-grid downsampling to about `k * c` seeds, one
//! cell per seed from the ORIGINAL points within `radius_m`, then KL-divergence pruning of the most
//! redundant cells until `k` remain.
