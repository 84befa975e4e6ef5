//! The reproducing (moment-corrected) stencil: sampled weights changed as little as
//! possible so that their *discrete* moments are exact.
//!
//! The plain weights w_k = hⁿ ζ_ε(k h) sample a kernel whose continuous moments vanish up
//! to its order, but on the lattice the sums Σ_k w_k (−k h)^α / α! are only close to
//! δ_{α,0}. Their error is the quadrature (h-)term of the method paper's error fit, which
//! is why the plain scheme needs eps/h ≥ 8. Taylor expansion of a smooth ρ,
//!
//! ```text
//! Σ_k w_k ρ(x − k h) = Σ_α [Σ_k w_k (−k h)^α / α!] ∂^α ρ(x),
//! ```
//!
//! shows that a value stencil reproduces every polynomial of total degree < P when
//! Σ_k w_k (−k h)^α / α! = δ_{α,0} for all |α| < P, and a gradient stencil for axis d when
//! the same sums equal δ_{α,e_d}. These are the reproducing conditions of RKPM and
//! corrected SPH, here imposed on a regular grid.
//!
//! Of all weights that satisfy them, the correction ([`super::Stencil::build`]) takes the ones closest to the sampled
//! weights in the Euclidean norm over the full stencil:
//! w = w̃ + A⁺ (t − A w̃), with A the (conditions × taps) matrix of scaled monomials
//! s^α / α!, s = −k h / ε (scaling by ε keeps A of order one whatever h). The sampled kernel
//! is smooth, so the change is small and smooth in k.
//!
//! Symmetry is kept exactly: the value stencil is even and its odd-degree sums vanish by
//! symmetry, so only the even-degree conditions are imposed, on the centre and the (k, −k)
//! pairs; a gradient stencil is odd and only its odd-degree conditions are imposed, on the
//! pairs. The full stencil's norm counts a pair twice, so the least-norm problem on the
//! pairs is weighted accordingly and gives the same weights as the full-stencil formula.
//! The semi-discrete operator thus stays non-dissipative, like the plain one.
//!
//! The pseudo-inverse comes from a singular value decomposition (nalgebra), so the
//! condition number of the scaled system is known; a system that is rank deficient or too
//! ill-conditioned is an error with its numbers, not a silent loss of accuracy.

use nalgebra::{DMatrix, DVector};

/// The largest condition number of a moment system (σ_max / σ_min of the matrix of scaled
/// monomials, pairs weighted, rows of unit length) that is accepted. Rounding in the
/// corrected weights is about this times 1e-16 relative to their size, so 1e8 keeps it
/// below 1e-8; a rank-deficient system (taps on too few lines to carry a monomial, such as
/// x⁵ on the 5 × 5 square of 2-D eps/h = 3, where x⁵ − 5x³ + 4x vanishes) comes out at 1e15
/// or more and is refused.
pub const MAX_CONDITION: f64 = 1e8;

/// What the correction did to a stencil (shown by `kpde check` and `kpde kernels`).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Correction {
    /// P: every monomial of total degree < P is reproduced.
    pub degree: usize,
    /// Number of reproducing conditions of each stencil, C(P − 1 + n, n).
    pub conditions: usize,
    /// The largest condition number among the value and gradient systems.
    pub condition: f64,
    /// max_k |w_k − w̃_k| / max_k |w̃_k| of the value stencil.
    pub value_change: f64,
    /// The same for the gradient stencils (largest over the axes).
    pub grad_change: f64,
}

/// Why a stencil could not be corrected.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ReproduceError {
    /// More conditions than taps.
    #[error(
        "reproduce = {degree} asks for C({degree} - 1 + {dim}, {dim}) = {conditions} moment conditions per stencil, \
         but the stencil has only {taps} taps (m = {half_width}, eps/h = {ratio:.3}); expected at most {taps} \
         conditions: a larger eps/h or a smaller reproduce{}", largest_note(*largest)
    )]
    TooFewTaps {
        /// P.
        degree: usize,
        /// Dimension.
        dim: usize,
        /// Number of conditions.
        conditions: usize,
        /// Number of taps.
        taps: usize,
        /// Half-width m.
        half_width: usize,
        /// ε/h.
        ratio: f64,
        /// The largest P that works on these taps (0: none).
        largest: usize,
    },
    /// The system is (nearly) singular.
    #[error(
        "reproduce = {degree}: the {which} stencil's moment system ({conditions} conditions on {unknowns} weights) has \
         condition number {condition:.3e}, above the limit {limit:.0e}; the taps (m = {half_width}, eps/h = \
         {ratio:.3}) do not determine the moments of degree < {degree}: a larger eps/h or a smaller reproduce{}",
         largest_note(*largest)
    )]
    IllConditioned {
        /// P.
        degree: usize,
        /// "value" or "gradient (axis d)".
        which: String,
        /// Conditions imposed on it (one parity).
        conditions: usize,
        /// Its free weights.
        unknowns: usize,
        /// The condition number found (infinite when rank deficient).
        condition: f64,
        /// [`MAX_CONDITION`].
        limit: f64,
        /// Half-width m.
        half_width: usize,
        /// ε/h.
        ratio: f64,
        /// The largest P that works on these taps (0: none).
        largest: usize,
    },
}

fn largest_note(largest: usize) -> String {
    if largest > 0 {
        format!(" (at this eps/h, reproduce = {largest} is the largest that works)")
    } else {
        String::new()
    }
}

impl ReproduceError {
    /// The same error with the largest workable P filled in.
    pub(crate) fn with_largest(mut self, p: usize) -> Self {
        match &mut self {
            ReproduceError::TooFewTaps { largest, .. } | ReproduceError::IllConditioned { largest, .. } => *largest = p,
        }
        self
    }
}

impl std::fmt::Display for Correction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "P = {}: discrete moments of degree < {} exact ({} conditions per stencil); the least-norm correction \
             moved the value weights by up to {:.1} % and the gradient weights by up to {:.1} % of their largest; \
             condition number {:.3} (limit {:.0e})",
            self.degree,
            self.degree,
            self.conditions,
            100.0 * self.value_change,
            100.0 * self.grad_change,
            self.condition,
            MAX_CONDITION
        )
    }
}

/// All multi-indices α ∈ Nⁿ with |α| < `degree`, by total degree, then lexicographically.
pub fn multi_indices(dim: usize, degree: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    for total in 0..degree {
        let mut alpha = vec![0usize; dim];
        push_with_total(&mut out, &mut alpha, 0, total);
    }
    out
}

fn push_with_total(out: &mut Vec<Vec<usize>>, alpha: &mut [usize], d: usize, left: usize) {
    if d + 1 == alpha.len() {
        alpha[d] = left;
        out.push(alpha.to_vec());
        return;
    }
    for a in (0..=left).rev() {
        alpha[d] = a;
        push_with_total(out, alpha, d + 1, left - a);
    }
}

/// C(P − 1 + n, n): the number of monomials of total degree < P in n variables.
pub fn condition_count(dim: usize, degree: usize) -> usize {
    if degree == 0 {
        return 0;
    }
    // C(P − 1 + n, n) = Π_{i=1..n} (P − 1 + i) / i, exact at every partial product.
    let mut c = 1usize;
    for i in 1..=dim {
        c = c * (degree - 1 + i) / i;
    }
    c
}

/// s^α / α! for a point s.
fn scaled_monomial(s: &[f64], alpha: &[usize]) -> f64 {
    let mut v = 1.0;
    for (&x, &a) in s.iter().zip(alpha) {
        let mut fact = 1.0;
        for i in 1..=a {
            fact *= i as f64;
        }
        v *= x.powi(a as i32) / fact;
    }
    v
}

/// The half-stencil as the correction sees it.
pub(crate) struct Half<'a> {
    pub dim: usize,
    pub h: f64,
    pub eps: f64,
    pub half_width: usize,
    /// Offsets of the pairs, `dim` each.
    pub offsets: &'a [i64],
}

/// Least-norm solution of `b · u = r` in the norm Σ_j c_j u_j², with its condition number.
/// The substitution v_j = √c_j u_j turns it into the Euclidean least-norm problem
/// (b C^{-1/2}) v = r, solved by the pseudo-inverse. Each row (with its entry of r) is first
/// scaled to unit length: that changes neither the constraints nor their least-norm
/// solution, but keeps the factorials of s^α / α! out of the condition number, which then
/// measures how well the taps determine the moments rather than how the rows are written.
fn least_norm(b: &DMatrix<f64>, c: &[f64], r: &DVector<f64>) -> (DVector<f64>, f64) {
    let mut bs = b.clone();
    let mut rs = r.clone();
    for (j, &cj) in c.iter().enumerate() {
        bs.column_mut(j).scale_mut(1.0 / cj.sqrt());
    }
    for i in 0..bs.nrows() {
        let norm = bs.row(i).norm();
        if norm > 0.0 {
            bs.row_mut(i).scale_mut(1.0 / norm);
            rs[i] /= norm;
        }
    }
    let svd = bs.svd(true, true);
    let smax = svd.singular_values.iter().cloned().fold(0.0, f64::max);
    let smin = svd.singular_values.iter().cloned().fold(f64::INFINITY, f64::min);
    let condition = if smin > 0.0 { smax / smin } else { f64::INFINITY };
    if condition.is_nan() || condition > MAX_CONDITION {
        return (DVector::zeros(c.len()), condition);
    }
    let v = svd.solve(&rs, 0.0).expect("U and V were computed");
    let u = DVector::from_iterator(c.len(), v.iter().zip(c).map(|(vj, cj)| vj / cj.sqrt()));
    (u, condition)
}

/// Correct the sampled weights of a stencil in place: `center` and `values` (one per pair)
/// for the value stencil, `grads` (`dim` per pair) for the gradient stencils, so that every
/// monomial of total degree < `degree` is reproduced ([module docs](self)).
pub(crate) fn correct(
    half: &Half<'_>,
    degree: usize,
    center: &mut f64,
    values: &mut [f64],
    grads: &mut [f64],
) -> Result<Correction, ReproduceError> {
    let Half {
        dim,
        h,
        eps,
        half_width,
        offsets,
    } = *half;
    let pairs = values.len();
    let taps = 2 * pairs + 1;
    let conditions = condition_count(dim, degree);
    let ratio = eps / h;
    if conditions > taps {
        return Err(ReproduceError::TooFewTaps {
            degree,
            dim,
            conditions,
            taps,
            half_width,
            ratio,
            largest: 0,
        });
    }
    let alphas = multi_indices(dim, degree);
    let (even, odd): (Vec<&Vec<usize>>, Vec<&Vec<usize>>) =
        alphas.iter().partition(|a| a.iter().sum::<usize>() % 2 == 0);
    // s_p = −k_p h / ε for each pair.
    let s: Vec<f64> = offsets.iter().map(|&k| -(k as f64) * h / eps).collect();
    let point = |p: usize| &s[p * dim..(p + 1) * dim];
    let ill = |which: String, conditions: usize, unknowns: usize, condition: f64| ReproduceError::IllConditioned {
        degree,
        which,
        conditions,
        unknowns,
        condition,
        limit: MAX_CONDITION,
        half_width,
        ratio,
        largest: 0,
    };
    let mut worst = 0.0f64;

    // Value stencil: unknowns (w_0, w_1 … w_pairs), a pair counting twice in the norm; the
    // even-degree sums over the full stencil are w_0 δ_{α,0} + Σ_p 2 w_p s_p^α / α!.
    let unknowns = pairs + 1;
    let mut b = DMatrix::<f64>::zeros(even.len(), unknowns);
    for (i, alpha) in even.iter().enumerate() {
        if alpha.iter().all(|&a| a == 0) {
            b[(i, 0)] = 1.0;
        }
        for p in 0..pairs {
            b[(i, p + 1)] = 2.0 * scaled_monomial(point(p), alpha);
        }
    }
    let mut cw = vec![2.0; unknowns];
    cw[0] = 1.0;
    let mut w = DVector::<f64>::zeros(unknowns);
    w[0] = *center;
    for p in 0..pairs {
        w[p + 1] = values[p];
    }
    let target = DVector::from_iterator(
        even.len(),
        even.iter().map(|a| if a.iter().all(|&x| x == 0) { 1.0 } else { 0.0 }),
    );
    let (du, cond) = least_norm(&b, &cw, &(target - &b * &w));
    if cond.is_nan() || cond > MAX_CONDITION {
        return Err(ill("value".into(), even.len(), unknowns, cond));
    }
    worst = worst.max(cond);
    let scale = w.amax();
    let value_change = if scale > 0.0 { du.amax() / scale } else { f64::INFINITY };
    *center += du[0];
    for p in 0..pairs {
        values[p] += du[p + 1];
    }

    // Gradient stencils, one per axis: unknowns ε·g_p on the pairs (odd), the odd-degree
    // sums Σ_p 2 (ε g_p) s_p^α / α! = δ_{α,e_d} (see the module docs for the scaling).
    let mut grad_change = 0.0f64;
    if !odd.is_empty() {
        let mut b = DMatrix::<f64>::zeros(odd.len(), pairs);
        for (i, alpha) in odd.iter().enumerate() {
            for p in 0..pairs {
                b[(i, p)] = 2.0 * scaled_monomial(point(p), alpha);
            }
        }
        let cg = vec![2.0; pairs];
        for d in 0..dim {
            let g = DVector::from_iterator(pairs, (0..pairs).map(|p| eps * grads[p * dim + d]));
            let target = DVector::from_iterator(
                odd.len(),
                odd.iter().map(|a| {
                    if a.iter().enumerate().all(|(e, &x)| x == usize::from(e == d)) {
                        1.0
                    } else {
                        0.0
                    }
                }),
            );
            let (du, cond) = least_norm(&b, &cg, &(target - &b * &g));
            if cond.is_nan() || cond > MAX_CONDITION {
                return Err(ill(format!("gradient (axis {d})"), odd.len(), pairs, cond));
            }
            worst = worst.max(cond);
            let scale = g.amax();
            grad_change = grad_change.max(if scale > 0.0 { du.amax() / scale } else { f64::INFINITY });
            for p in 0..pairs {
                grads[p * dim + d] = (g[p] + du[p]) / eps;
            }
        }
    }
    Ok(Correction {
        degree,
        conditions,
        condition: worst,
        value_change,
        grad_change,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn multi_indices_count_and_order() {
        assert_eq!(multi_indices(1, 4), vec![vec![0], vec![1], vec![2], vec![3]]);
        assert_eq!(
            multi_indices(2, 3),
            vec![vec![0, 0], vec![1, 0], vec![0, 1], vec![2, 0], vec![1, 1], vec![0, 2]]
        );
        for dim in 1..=4 {
            for p in 0..9 {
                assert_eq!(multi_indices(dim, p).len(), condition_count(dim, p), "dim {dim} P {p}");
            }
        }
        // C(P − 1 + n, n) by hand: P = 6 in 2-D is 21, in 3-D 56.
        assert_eq!(condition_count(2, 6), 21);
        assert_eq!(condition_count(3, 6), 56);
        assert_eq!(condition_count(1, 7), 7);
    }
}
