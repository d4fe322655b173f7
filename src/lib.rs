//! lbdem: a D3Q19 lattice Boltzmann fluid coupled to a discrete element model of spheres
//! through Noble & Torczynski's immersed moving boundary, packaged as a batch-job runner.
//!
//! Data flows one way (docs/design.md, docs/architecture.md): a job file ([`job`]) becomes a
//! [`scene::Scene`] (pure data); the scene becomes a [`sim::Model`] (what is fixed) and a
//! [`sim::State`] (what evolves); the runner ([`run`]) advances the state and hands it to the
//! [`checkpoint`] and [`output`] writers.
//!
//! Imports run one way: [`units`] and [`simd`] import nothing of the crate, [`host`] only
//! [`simd`] (the kernels' level, for the machine's line in logs and bench tables); [`lbm`] and
//! [`dem`] import neither each other nor anything above them; [`coupling`] imports both;
//! [`scene`] builds on [`dem`]; [`sim`] aggregates the physics; [`observe`] and [`output`] read
//! plain data; [`checkpoint`] encodes a [`sim::State`]; [`job`] reads job files into scenes;
//! [`run`] drives a job; [`testing`] holds fixtures; [`mod@bench`] measures; [`cli`] is on top and
//! alone decides exit codes.

pub mod bench;
pub mod checkpoint;
pub mod cli;
pub mod coupling;
pub mod dem;
pub mod host;
pub mod job;
pub mod lbm;
pub mod observe;
pub mod output;
pub mod run;
pub mod scene;
pub mod sim;
pub mod simd;
pub mod testing;
pub mod units;
