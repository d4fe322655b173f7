//! Fixtures shared by the test suite and the benchmarks: synthetic fluid states, static
//! packings on a lattice and settled packings of the paper's grains. Nothing here runs in a
//! job.

pub mod fluid;
pub mod grains;
pub mod packing;
