//! coupling (under construction).
