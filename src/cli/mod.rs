//! The command line's parts beside `main.rs`: arguments, the study commands, MPI, the playground.

pub mod args;
#[cfg(feature = "mpi")]
pub mod mpi;
#[cfg(feature = "serve")]
pub mod serve;
pub mod study;
