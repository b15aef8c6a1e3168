//! Shared fixtures of the criterion benchmarks: deterministic, realistic inputs.
