//! The command line's parts beside `main.rs`: arguments, the study commands, MPI.

pub mod args;
#[cfg(feature = "mpi")]
pub mod mpi;
pub mod study;
