//! Building a state: the pure-data [`Scene`] a job becomes ([`description`]), and the random
//! insertion of grains ([`insert`]). `State::from_scene` and `State::fork` (src/sim/) use
//! them; this layer never imports `job`.

pub mod description;
pub mod insert;

pub use description::Scene;
