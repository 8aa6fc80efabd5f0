//! linalg (in progress).
