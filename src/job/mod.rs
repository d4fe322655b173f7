//! job (under construction).

pub mod lock;
pub mod signals;
