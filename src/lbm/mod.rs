//! The fluid: D3Q19 lattice constants, storage, the fused stream+collide kernel, walls.
//! (Under construction; see psm.rs for the coupling contract.)

pub mod psm;
pub use psm::PartialSolid;
