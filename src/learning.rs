//! learning (in progress).
