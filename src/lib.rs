//! lbdem: a D3Q19 lattice Boltzmann fluid coupled to a discrete element model of spheres
//! through Noble & Torczynski's immersed moving boundary, packaged as a batch-job runner.
//!
//! Data flows one way (see `../shared/DESIGN.md` and `docs/architecture.md`): a job file
//! ([`job`]) becomes a [`scene::Scene`] (pure data), the scene becomes a [`state::State`]
//! (everything that evolves), and the runner advances the state and hands snapshots of it to
//! the [`checkpoint`] and [`output`] writers.
//!
//! Imports run downwards only: [`lbm`] and [`dem`] import neither each other nor anything
//! above them; [`coupling`] imports both; [`state`] aggregates them; [`scene`], [`observe`],
//! [`checkpoint`] and [`output`] read or build a state; [`job`] drives them all; [`cli`] is on top.

pub mod checkpoint;
pub mod cli;
pub mod coupling;
pub mod dem;
pub mod job;
pub mod lbm;
pub mod observe;
pub mod output;
pub mod scene;
pub mod simd;
pub mod state;
pub mod units;
