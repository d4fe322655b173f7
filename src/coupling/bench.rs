//! Timing of the coupling (placeholder, filled once the fluid kernel lands).
