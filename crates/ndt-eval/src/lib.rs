//! `ndt-eval`: the Oxford benchmark evaluation protocol (Recall@N, Recall@1%, average similarity),
//! results JSON, Table I rendering and recall plots. Never depends on `ndt-net`.
