//! The Burgers benchmark of the method paper §6, series A and B, exactly as set up in
//! errata §3 (which also corrects the sign of f, errata §1):
//!
//! ```text
//! ∂t ρ − ρ ∂x ρ = [(1 − ψ) ψ'](x + t),   ρ(0, x) = ψ(x),   exact ρ(t, x) = ψ(x + t)
//! f(t, x, ρ, ρx) = −ρ ρx − [(1 − ψ) ψ'](x + t)
//! ```
//!
//! on grid points in Ω₁ = [−1.25, 0.75], T = 0.5, with δ = 0.5 and ψ(s) = δ⁻¹ θ(|s|/δ).
//!
//! * Series A: kernel η^{4,4} from φ_{1,2} with a = (1, 4/5) (n = 1 weights); θ is the same
//!   two-term combination of φ̃(r) = (9/16)(1 − r)₊⁶(35r² + 18r + 3), the φ_{2,2} shape
//!   normalised on the line.
//! * Series B: kernel φ_{1,1}; θ(r) = (3/2)(1 − r)₊⁴(4r + 1), the φ_{2,1} shape normalised
//!   on the line.

use super::{field, Boundary, Problem};
use crate::kernel::{Kernel, RadialFunction, Wendland};
use crate::rhs::PointFlux;
use std::sync::Arc;

/// The two series of the paper's §6.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Series {
    /// Order-4 kernel, smooth data (Table 3).
    A,
    /// Order-2 kernel, rougher data (Table 4).
    B,
}

/// A series name other than A or B.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("unknown series '{0}', expected A or B")]
pub struct UnknownSeries(pub String);

impl std::str::FromStr for Series {
    type Err = UnknownSeries;
    fn from_str(s: &str) -> Result<Self, UnknownSeries> {
        match s {
            "A" | "a" => Ok(Series::A),
            "B" | "b" => Ok(Series::B),
            other => Err(UnknownSeries(other.to_string())),
        }
    }
}

/// δ of the paper's initial data (half-width of the bump).
pub const DELTA: f64 = 0.5;

/// The profile θ of the initial data ψ(s) = δ⁻¹ θ(|s|/δ).
pub fn data_profile(series: Series) -> Arc<dyn RadialFunction> {
    match series {
        Series::A => {
            let shape = Arc::new(Wendland::with_normalisation(2, 2, 1));
            Arc::new(Kernel::new(shape, 1, &[1.0, 0.8]).expect("valid scales"))
        }
        Series::B => Arc::new(Wendland::with_normalisation(2, 1, 1)),
    }
}

/// The scheme's kernel of a series.
pub fn kernel(series: Series) -> Kernel {
    match series {
        Series::A => Kernel::wendland(1, 2, 4).expect("order 4 has default scales"),
        Series::B => Kernel::wendland(1, 1, 2).expect("order 2 has default scales"),
    }
}

/// ψ(s) and ψ'(s) for a profile θ.
pub fn psi(theta: &dyn RadialFunction, s: f64) -> (f64, f64) {
    let r = s.abs() / DELTA;
    if r >= theta.support() {
        return (0.0, 0.0);
    }
    let (v, d) = theta.value_and_derivative(r);
    let d = d / (DELTA * DELTA) * s.signum();
    (v / DELTA, if s == 0.0 { 0.0 } else { d })
}

/// The Burgers benchmark problem of a series.
pub fn burgers(series: Series) -> Problem {
    let theta = data_profile(series);
    let th_f = theta.clone();
    let flux = PointFlux::new(1, move |t: f64, x: &[f64], rho: f64, g: &[f64]| {
        let (p, dp) = psi(&*th_f, x[0] + t);
        -rho * g[0] - (1.0 - p) * dp
    });
    let th_i = theta.clone();
    let th_e = theta;
    Problem {
        title: format!("Burgers benchmark, series {series:?} (method paper §6)"),
        dim: 1,
        lower: vec![-1.25],
        upper: vec![0.75],
        boundary: vec![Boundary::Zero; 1],
        t_end: 0.5,
        flux: Arc::new(flux),
        initial: field(move |_t: f64, x: &[f64]| psi(&*th_i, x[0]).0),
        exact: Some(field(move |t: f64, x: &[f64]| psi(&*th_e, x[0] + t).0)),
        derivatives: None,
    }
}
