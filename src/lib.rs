//! # kpde — a kernel-based Eulerian solver for first-order evolution PDEs
//!
//! kpde solves ∂t ρ + f(t, x, ρ, ∇ρ) = 0 on Rⁿ, ρ(0, ·) = ρ₀, with the scheme of Ramming &
//! Wendland, *A kernel-based discretisation method for first order partial differential
//! equations of evolution type*: the unknowns are coefficients ρ_i on the grid x_i = i·h,
//! the solution and its gradient are reconstructed by discrete convolution with a compactly
//! supported kernel ζ_ε (equations (2.6), (2.7)), and the system
//! ρ_i' = −f(t, x_i, \[ρ\]_i, ∇\[ρ\]_i) (Theorem 2.2) is integrated with Runge–Kutta.
//!
//! Data flows one way: [`problem`] (a `.kpde` file read by [`problem::load`], its
//! expressions compiled by [`expr`]) → [`kernel`] + [`grid`] → [`stencil`] → [`rhs`] →
//! [`integrate`] → [`metrics`]; [`solve::solve`] runs the whole pipeline.
//!
//! From a problem file, as `kpde run` does it:
//!
//! ```
//! use kpde::problem::load::{load_file, Overrides};
//! use kpde::solve::{solve, SolveOptions};
//!
//! // Series B of the paper at a coarse resolution (Table 4: 3.12e-2 at h = 2⁻⁹, ε = 2⁻⁶).
//! let overrides = Overrides { h: Some("2^-9".into()), eps: Some("2^-6".into()), ..Default::default() };
//! let loaded = load_file("problems/burgers_b.kpde".as_ref(), &overrides).unwrap();
//! let scheme = loaded.discretisation();
//! // The file's cfl = 0.5 of the stable step computed from the stencil and ∂f/∂(∇ρ).
//! let options = SolveOptions { time_step: loaded.step, ..SolveOptions::default() };
//! let sol = solve(&loaded.problem, &scheme, &options).unwrap();
//! let err = sol.errors.unwrap().linf_error;
//! assert!((err / 3.12e-2 - 1.0).abs() < 0.05, "{err}");
//! ```
//!
//! The same with the problem written in Rust:
//!
//! ```
//! use kpde::problem::benchmarks::{burgers, kernel, Series};
//! use kpde::solve::{solve, Discretisation, SolveOptions};
//!
//! // The paper's series B at a coarse resolution (Table 4: 3.12e-2 at h = 2⁻⁹, ε = 2⁻⁶).
//! let problem = burgers(Series::B);
//! let scheme = Discretisation { kernel: kernel(Series::B), h: 2f64.powi(-9), eps: 2f64.powi(-6) };
//! let sol = solve(&problem, &scheme, &SolveOptions::default()).unwrap();
//! let err = sol.errors.unwrap().linf_error;
//! assert!((err / 3.12e-2 - 1.0).abs() < 0.05);
//! ```

#![warn(missing_docs)]

pub mod calibrate;
pub mod check;
pub mod decomposition;
#[cfg(feature = "mpi")]
pub mod distributed;
pub mod expr;
pub mod fields;
pub mod files;
pub mod grid;
pub mod integrate;
pub mod kernel;
pub mod metrics;
pub mod output;
pub mod problem;
pub mod rhs;
pub mod run;
pub mod solve;
pub mod stability;
pub mod stencil;
pub mod sweep;
