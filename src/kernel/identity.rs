//! Kernel family `identity` (filled in by the kernel work).
