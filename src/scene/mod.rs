//! Building a state: random insertion of grains (the rest of the scene layer is the lead's).

pub mod insert;
