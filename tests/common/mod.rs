//! Helpers for the precision tests: double-double arithmetic and the N-space oracle.
pub mod dd;
pub mod reference;
