//! The batch runner's job layer: the job file schema and its validation ([`spec`],
//! [`validate`], [`error`]), fork resolution ([`resolve`]) and the `lbdem check` report
//! ([`check`]). A job becomes a [`crate::scene::description::Scene`] through
//! [`spec::JobSpec::to_scene`].

pub mod check;
pub mod error;
pub mod resolve;
pub mod spec;
pub mod validate;
