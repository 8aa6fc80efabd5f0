//! evidence (in progress).
