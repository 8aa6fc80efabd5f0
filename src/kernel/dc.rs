//! Kernel family `dc` (filled in by the kernel work).
