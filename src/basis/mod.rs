//! basis (in progress).
