//! The simulation: everything that evolves ([`State`]), everything derived from the job that
//! does not ([`Model`]), the coupled time step and the deposition protocol.
//!
//! A job's scene becomes a [`Model`] (kernel parameters in each kernel's units, built once per
//! run) and a [`State`] (the clock, the stage, the particles with their contacts and walls, the
//! fluid's distributions, the observers' reference data). [`State::advance`] runs the coupled
//! step: the covered cells' build, the fluid step, the hydrodynamic forces and the DEM
//! sub-steps. Derived structures (neighbour lists, the covered-cell set, scratch buffers) are
//! not state: they are rebuilt from it and never change a result, so a resumed run ends
//! bitwise where an uninterrupted one ends. The checkpoint encoding of a [`State`] lives in
//! [`crate::checkpoint::state`].

mod fork;
mod guard;
mod model;
mod probe;
mod protocol;
mod state;
mod step;

pub use guard::{hard_limits, Excursion, GuardLog, EXCURSION_GUARD_EVERY};
pub use model::{
    lubrication, memory_parts, DemModel, DepositionModel, FluidModel, InsertionModel, MemoryParts,
    Model,
};
pub use probe::{read_probe, ProbeReading};
pub use protocol::{PendingInsert, WAVE_SOLID_FRACTION};
pub use state::{Clock, Lineage, ObserverState, Stage, State, StateError, Unstable};
pub use step::StepPhases;
