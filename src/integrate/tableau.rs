//! Butcher tableaux of explicit Runge–Kutta methods, stored as data.
//!
//! A method with s stages advances y' = F(t, y) by
//!
//! ```text
//! k_i     = F(t_n + c_i dt, y_n + dt Σ_{j<i} a_ij k_j),   i = 1..s
//! y_{n+1} = y_n + dt Σ_i b_i k_i
//! ```
//!
//! An embedded pair also has weights b̂ of a lower order; y_{n+1} − ŷ_{n+1} =
//! dt Σ_i (b_i − b̂_i) k_i estimates the local error for step-size control.

/// An explicit Runge–Kutta method.
#[derive(Clone, Debug, PartialEq)]
pub struct Tableau {
    /// Short name (as used in problem files: `rk4`, `ssprk3`, `euler`).
    pub name: &'static str,
    /// Classical order of accuracy.
    pub order: usize,
    /// Nodes c_i.
    pub c: Vec<f64>,
    /// Strictly lower-triangular coefficients a_ij (row i has i entries).
    pub a: Vec<Vec<f64>>,
    /// Weights b_i.
    pub b: Vec<f64>,
    /// Weights b̂_i of the embedded lower-order method, if this is an embedded pair.
    pub b_hat: Option<Vec<f64>>,
    /// Order of the embedded method (0 if none).
    pub order_embedded: usize,
    /// Where the coefficients come from.
    pub source: &'static str,
}

impl Tableau {
    /// The classical fourth-order method (Kutta 1901); the method paper's §6 uses it.
    pub fn rk4() -> Self {
        Tableau {
            name: "rk4",
            order: 4,
            c: vec![0.0, 0.5, 0.5, 1.0],
            a: vec![vec![], vec![0.5], vec![0.0, 0.5], vec![0.0, 0.0, 1.0]],
            b: vec![1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0],
            b_hat: None,
            order_embedded: 0,
            source: "W. Kutta (1901); classical RK4",
        }
    }

    /// The three-stage, third-order strong-stability-preserving method of Shu and Osher
    /// (1988), written in Butcher form.
    pub fn ssprk3() -> Self {
        Tableau {
            name: "ssprk3",
            order: 3,
            c: vec![0.0, 1.0, 0.5],
            a: vec![vec![], vec![1.0], vec![0.25, 0.25]],
            b: vec![1.0 / 6.0, 1.0 / 6.0, 2.0 / 3.0],
            b_hat: None,
            order_embedded: 0,
            source: "C.-W. Shu, S. Osher, J. Comput. Phys. 77 (1988), SSP-RK(3,3)",
        }
    }

    /// Forward Euler, first order.
    pub fn euler() -> Self {
        Tableau {
            name: "euler",
            order: 1,
            c: vec![0.0],
            a: vec![vec![]],
            b: vec![1.0],
            b_hat: None,
            order_embedded: 0,
            source: "L. Euler (1768); forward Euler",
        }
    }

    /// The Bogacki–Shampine 3(2) pair: third order with an embedded second-order method;
    /// the last stage is evaluated at the new point (first same as last), so an accepted
    /// step costs three new evaluations.
    pub fn bs32() -> Self {
        Tableau {
            name: "bs32",
            order: 3,
            c: vec![0.0, 0.5, 0.75, 1.0],
            a: vec![
                vec![],
                vec![0.5],
                vec![0.0, 0.75],
                vec![2.0 / 9.0, 1.0 / 3.0, 4.0 / 9.0],
            ],
            b: vec![2.0 / 9.0, 1.0 / 3.0, 4.0 / 9.0, 0.0],
            b_hat: Some(vec![7.0 / 24.0, 0.25, 1.0 / 3.0, 0.125]),
            order_embedded: 2,
            source: "P. Bogacki, L. F. Shampine, Appl. Math. Lett. 2 (1989), the 3(2) pair",
        }
    }

    /// True if the last stage is the new point itself (a_s = b, c_s = 1): its evaluation is
    /// the first stage of the next step.
    pub fn fsal(&self) -> bool {
        let s = self.stages();
        s > 1 && self.c[s - 1] == 1.0 && self.a[s - 1].iter().zip(&self.b).all(|(a, b)| a == b) && self.b[s - 1] == 0.0
    }

    /// Look a method up by its name.
    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "rk4" => Some(Self::rk4()),
            "ssprk3" => Some(Self::ssprk3()),
            "euler" => Some(Self::euler()),
            "bs32" => Some(Self::bs32()),
            _ => None,
        }
    }

    /// Names accepted by [`by_name`](Self::by_name).
    pub const NAMES: [&'static str; 4] = ["rk4", "ssprk3", "euler", "bs32"];

    /// Number of stages.
    pub fn stages(&self) -> usize {
        self.b.len()
    }

    /// Check the structural and order-1..=3 consistency conditions; returns the first violated.
    pub fn check(&self) -> Result<(), TableauError> {
        let s = self.stages();
        if self.c.len() != s || self.a.len() != s {
            return Err(TableauError::Shape("c, a and b must have one entry per stage"));
        }
        for (i, row) in self.a.iter().enumerate() {
            if row.len() != i {
                return Err(TableauError::RowLength { row: i });
            }
            let sum: f64 = row.iter().sum();
            if (sum - self.c[i]).abs() > 1e-14 {
                return Err(TableauError::RowSum {
                    row: i,
                    sum,
                    c: self.c[i],
                });
            }
        }
        let b1: f64 = self.b.iter().sum();
        if (b1 - 1.0).abs() > 1e-14 {
            return Err(TableauError::Condition {
                sum: "Σ b_i",
                value: b1,
                expected: "1",
            });
        }
        if self.order >= 2 {
            let v: f64 = self.b.iter().zip(&self.c).map(|(b, c)| b * c).sum();
            if (v - 0.5).abs() > 1e-14 {
                return Err(TableauError::Condition {
                    sum: "Σ b_i c_i",
                    value: v,
                    expected: "1/2 for order 2",
                });
            }
        }
        if self.order >= 3 {
            let v: f64 = self.b.iter().zip(&self.c).map(|(b, c)| b * c * c).sum();
            if (v - 1.0 / 3.0).abs() > 1e-14 {
                return Err(TableauError::Condition {
                    sum: "Σ b_i c_i²",
                    value: v,
                    expected: "1/3 for order 3",
                });
            }
        }
        if let Some(bh) = &self.b_hat {
            if bh.len() != s {
                return Err(TableauError::Shape("b_hat must have one entry per stage"));
            }
            let sum: f64 = bh.iter().sum();
            if (sum - 1.0).abs() > 1e-14 {
                return Err(TableauError::Condition {
                    sum: "Σ b̂_i",
                    value: sum,
                    expected: "1",
                });
            }
            if self.order_embedded >= 2 {
                let v: f64 = bh.iter().zip(&self.c).map(|(b, c)| b * c).sum();
                if (v - 0.5).abs() > 1e-14 {
                    return Err(TableauError::Condition {
                        sum: "Σ b̂_i c_i",
                        value: v,
                        expected: "1/2 for an embedded order 2",
                    });
                }
            }
        }
        Ok(())
    }
}

/// A Butcher tableau that is not a consistent explicit method of its stated order.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TableauError {
    /// Arrays of the wrong lengths.
    #[error("{0}")]
    Shape(&'static str),
    /// Row `row` of a is not strictly lower triangular.
    #[error("row {row} of a must have {row} entries (explicit method)")]
    RowLength {
        /// The row.
        row: usize,
    },
    /// A row of a does not sum to its node.
    #[error("row sum of a ({sum}) differs from c_{row} = {c}")]
    RowSum {
        /// The row.
        row: usize,
        /// Its sum.
        sum: f64,
        /// c_row.
        c: f64,
    },
    /// An order condition fails.
    #[error("{sum} = {value}, must be {expected}")]
    Condition {
        /// The sum, as written.
        sum: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tableaux_are_consistent() {
        for name in Tableau::NAMES {
            let t = Tableau::by_name(name).unwrap();
            t.check().unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        assert!(Tableau::by_name("rk5").is_none());
        assert!(Tableau::bs32().fsal());
        assert!(!Tableau::rk4().fsal());
    }
}
