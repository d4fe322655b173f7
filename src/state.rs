//! State (under construction).
