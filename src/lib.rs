//! # kpde — a kernel-based Eulerian solver for first-order evolution PDEs
//!
//! kpde solves ∂t ρ + f(t, x, ρ, ∇ρ) = 0 on Rⁿ, ρ(0, ·) = ρ₀, with the scheme of Ramming &
//! Wendland, *A kernel-based discretisation method for first order partial differential
//! equations of evolution type*: the unknowns are coefficients ρ_i on the grid x_i = i·h,
//! the solution and its gradient are reconstructed by discrete convolution with a compactly
//! supported kernel ζ_ε (equations (2.6), (2.7)), and the system
//! ρ_i' = −f(t, x_i, \[ρ\]_i, ∇\[ρ\]_i) (Theorem 2.2) is integrated with Runge–Kutta.
//!
//! The layers, lowest first (docs/ARCHITECTURE.md draws them; `tests/architecture.rs`
//! checks that no module reaches up or sideways): [`scan`] → [`fields`], [`files`], [`kernel`],
//! [`integrate`], [`metrics`] → [`grid`] → [`stencil`], [`decomposition`], [`expr`] →
//! [`rhs`] → [`stability`], [`calibrate`], [`problem`] → [`solve`] (the one time loop,
//! generic over [`solve::Comm`]) → `distributed` (MPI), [`output`] → [`run`] (the one run
//! path of every front end), [`sweep`] → [`check`].
//!
//! From a problem file, as `kpde run` does it — [`run::Run`] applies the resource guard,
//! the engine choice and the checkpoints and returns every figure of `summary.json`:
//!
//! ```
//! use kpde::problem::load::{load_file, Overrides};
//! use kpde::run::{Cancel, Quiet, Run, Settings};
//!
//! // Series B of the paper at a coarse resolution (Table 4: 3.12e-2 at h = 2⁻⁹, ε = 2⁻⁶).
//! let overrides = Overrides { h: Some("2^-9".into()), eps: Some("2^-6".into()), ..Default::default() };
//! let mut loaded = load_file("problems/burgers_b.kpde".as_ref(), &overrides).unwrap();
//! loaded.output = None; // no files (`Run::load` would write where the file's [output] says)
//! let run = Run::new(loaded, overrides, Settings::default(), None, 1).unwrap();
//! // The file's cfl = 0.5 of the stable step computed from the stencil and ∂f/∂(∇ρ).
//! let summary = run.execute(&mut Quiet, &Cancel::new()).unwrap();
//! let err = summary.linf_error.unwrap();
//! assert!((err / 3.12e-2 - 1.0).abs() < 0.05, "{err}");
//! assert_eq!(summary.engine_calibration.source, "built-in");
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
//! let scheme = Discretisation { kernel: kernel(Series::B), h: 2f64.powi(-9), eps: 2f64.powi(-6), reproduce: 0 };
//! let sol = solve(&problem, &scheme, &SolveOptions::default()).unwrap();
//! let err = sol.errors.unwrap().linf_error;
//! assert!((err / 3.12e-2 - 1.0).abs() < 0.05);
//! ```

#![warn(missing_docs)]

pub mod accuracy;
pub mod calibrate;
pub mod check;
pub mod decomposition;
#[cfg(feature = "mpi")]
pub mod distributed;
pub mod expr;
pub mod fields;
pub mod files;
pub mod grid;
pub mod guards;
pub mod integrate;
pub mod kernel;
pub mod metrics;
pub mod output;
pub mod problem;
pub mod rhs;
pub mod run;
pub mod scan;
#[cfg(feature = "serve")]
pub mod serve;
pub mod solve;
pub mod stability;
pub mod stencil;
pub mod sweep;
