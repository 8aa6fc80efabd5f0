//! Kernel family `obf` (filled in by the kernel work).
