//! Kernel family `ss` (filled in by the kernel work).
