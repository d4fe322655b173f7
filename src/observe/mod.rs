//! observe (under construction).
