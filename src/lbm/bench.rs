//! Benchmarks (todo)
