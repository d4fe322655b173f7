//! dem (under construction).
