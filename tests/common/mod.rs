//! The integration tests' one shared module, reached from every test file as
//! `mod common;`: the generator, the binary runner, the printer fixture, data
//! drawn from a kernel prior, the PNG and finite-difference checks, the
//! double-double oracle, the seed corpus and the GPU backends.
// Each test binary uses part of this module; the rest is not dead code.
#![allow(dead_code)]
pub mod compare;
pub mod corpus;
pub mod dd;
pub mod fd;
pub mod fixtures;
pub mod folder;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod lcg;
pub mod png;
pub mod printer;
pub mod prior_data;
pub mod reference;
pub mod runner;
pub mod small_loop;
