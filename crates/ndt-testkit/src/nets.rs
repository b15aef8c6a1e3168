//! Tiny network configs (feature `net`): one encoder layer, `d_model` 8, so end-to-end tests
//! of the binaries and the benchmark tasks run in well under a second per forward.

use ndt_net::NetConfig;

/// A tiny network (one layer, `d_model` 8, 2 heads, 4 clusters) of `n_cells` cells and
/// `output_dim` descriptors, with the paper's other settings.
pub fn tiny_net(n_cells: usize, output_dim: usize, seed: u64) -> NetConfig {
    NetConfig {
        n_cells,
        d_model: 8,
        heads: 2,
        feed_forward: 16,
        layers: 1,
        emb_dims: 16,
        clusters: 4,
        output_dim,
        seed,
        ..NetConfig::paper()
    }
}
