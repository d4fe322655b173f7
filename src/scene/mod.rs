//! scene (under construction): building a State from a [`description::Scene`].

pub mod description;

pub use description::Scene;
