//! The raw contents of a `.kpde` problem file (TOML), as serde reads them: no maths yet.
//!
//! Unknown keys are rejected (`deny_unknown_fields`), so a misspelt key is an error rather
//! than a silently ignored setting. Numbers that may be constant expressions (`h = "2^-12"`)
//! are read as [`NumberOrExpr`] and evaluated later, when the problem is built.

use serde::Deserialize;

/// A number written either as a TOML number or as a constant expression string.
#[derive(Clone, Debug, PartialEq)]
pub enum NumberOrExpr {
    /// A TOML number (integer or float).
    Number(f64),
    /// An expression such as `"2^-12"` or `"pi/4"`.
    Expr(String),
}

impl<'de> Deserialize<'de> for NumberOrExpr {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl serde::de::Visitor<'_> for Visit {
            type Value = NumberOrExpr;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "a number or a constant expression in quotes such as \"2^-12\"")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Self::Value, E> {
                Ok(NumberOrExpr::Number(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Self::Value, E> {
                Ok(NumberOrExpr::Number(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Self::Value, E> {
                Ok(NumberOrExpr::Number(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Self::Value, E> {
                Ok(NumberOrExpr::Expr(v.to_string()))
            }
        }
        d.deserialize_any(Visit)
    }
}

impl std::fmt::Display for NumberOrExpr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NumberOrExpr::Number(v) => write!(f, "{v}"),
            NumberOrExpr::Expr(s) => write!(f, "\"{s}\""),
        }
    }
}

/// A whole problem file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// Title for reports.
    pub title: Option<String>,
    /// Space dimension.
    pub dim: usize,
    /// The equation.
    pub pde: PdeSpec,
    /// Named constants, in file order (later ones may use earlier ones).
    #[serde(default)]
    pub params: toml::Table,
    /// Helper functions: `"name(args)" = "expression"`, in file order.
    #[serde(default)]
    pub functions: toml::Table,
    /// The box and final time.
    pub domain: DomainSpec,
    /// The kernel.
    #[serde(default)]
    pub kernel: KernelSpec,
    /// h and ε.
    pub discretisation: DiscretisationSpec,
    /// Time stepping.
    #[serde(default)]
    pub time: TimeSpec,
    /// Output.
    #[serde(default)]
    pub output: OutputSpec,
    /// The validity guards.
    #[serde(default)]
    pub checks: ChecksSpec,
}

/// `[checks]`: what the guards do (`"warn"`, `"stop"` or `"off"`); every key optional.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChecksSpec {
    /// The solution reaching a zero edge of the box.
    pub edge: Option<String>,
    /// The solution ceasing to be smooth (a shock or kink forming).
    pub smoothness: Option<String>,
}

/// `[pde]`: f, ρ₀ and optionally the exact solution.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdeSpec {
    /// f(t, x, rho, grad rho).
    pub f: String,
    /// ρ₀(x).
    pub initial: String,
    /// ρ(t, x), optional.
    pub exact: Option<String>,
}

/// `[domain]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DomainSpec {
    /// Lower corner.
    pub lower: Vec<NumberOrExpr>,
    /// Upper corner.
    pub upper: Vec<NumberOrExpr>,
    /// Final time.
    pub t_end: NumberOrExpr,
    /// `"zero"` (default), `"periodic"`, or one of them per axis.
    pub boundary: Option<BoundarySpec>,
}

/// `[domain] boundary`: one word for every axis, or a list with one per axis.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum BoundarySpec {
    /// The same for every axis.
    All(String),
    /// One per axis.
    PerAxis(Vec<String>),
}

/// `[kernel]`; every key optional.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KernelSpec {
    /// Base function family (only `"wendland"` so far).
    pub base: Option<String>,
    /// Smoothness parameter k of φ_{n,k}.
    pub k: Option<usize>,
    /// Order (even, ≥ 2).
    pub order: Option<usize>,
    /// Scales a_j of Proposition 5.1.
    pub scales: Option<Vec<f64>>,
    /// P > 0: grid weights corrected to reproduce every monomial of degree < P.
    pub reproduce: Option<usize>,
}

/// `[discretisation]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscretisationSpec {
    /// Grid spacing.
    pub h: NumberOrExpr,
    /// Kernel scale.
    pub eps: NumberOrExpr,
    /// Accuracy on request: the L∞ error of \[ρ\] at t_end to reach (h and ε are then the
    /// anchor of the pilot solves, not the run's).
    pub tol: Option<NumberOrExpr>,
}

/// `[time]`; every key optional.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeSpec {
    /// Runge–Kutta method name.
    pub scheme: Option<String>,
    /// Fraction of the computed stable step.
    pub cfl: Option<f64>,
    /// A fixed time step instead.
    pub dt: Option<NumberOrExpr>,
    /// Relative tolerance of adaptive stepping (bs32).
    pub rtol: Option<f64>,
    /// Absolute tolerance of adaptive stepping.
    pub atol: Option<f64>,
    /// Blow-up threshold: max|ρ| beyond this factor times its initial value stops the run.
    pub max_growth: Option<f64>,
}

/// `[output]`; every key optional.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// Directory for snapshots and the summary.
    pub dir: Option<String>,
    /// Snapshot interval in t.
    pub every: Option<f64>,
    /// How `.vti` snapshots store their arrays: `"binary"` (default) or `"ascii"`.
    pub vtk: Option<String>,
}

/// Read a problem file's text. The error message is toml's, which names the line, the
/// column and, for an unknown key, the key and the allowed ones.
pub fn from_str(text: &str) -> Result<Spec, toml::de::Error> {
    toml::from_str(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_keys_are_rejected_with_their_name() {
        let text = "dim = 1\nspeed = 3\n[pde]\nf = \"rho_x\"\ninitial = \"x\"\n[domain]\nlower = [0]\nupper = [1]\nt_end = 1\n[discretisation]\nh = 0.1\neps = 0.2\n";
        let e = from_str(text).unwrap_err().to_string();
        assert!(e.contains("speed"), "{e}");
        let ok = text.replace("speed = 3\n", "");
        let s = from_str(&ok).unwrap();
        assert_eq!(s.domain.t_end, NumberOrExpr::Number(1.0));
        assert_eq!(s.discretisation.h, NumberOrExpr::Number(0.1));
        let typo = ok.replace("[pde]\nf", "[pde]\nflux");
        assert!(from_str(&typo).unwrap_err().to_string().contains("flux"));
    }
}
