//! Kernel family `tc` (filled in by the kernel work).
