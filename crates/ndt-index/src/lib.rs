//! `ndt-index`: a descriptor database (rows of f32 plus place metadata) and exact k-nearest
//! retrieval by batched matrix products, with a KD-tree backend as an option.
