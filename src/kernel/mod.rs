//! Radial convolution kernels ζ(x) = η(|x|) of prescribed order (method paper §5).
//!
//! * [`Wendland`]: the base functions φ_{n,k} of Table 1, constructed exactly for any
//!   dimension n and smoothness k.
//! * [`Kernel`]: the high-order combination η(r) = Σ_j λ_j φ(r / a_j) of Proposition 5.1,
//!   of order 2ℓ for ℓ distinct scales a_j, with
//!   λ_j = a_j^{−n} ∏_{i≠j} a_i² / (a_i² − a_j²)   (errata §2: computed, never tabulated).
//!
//! A kernel knows nothing of grids; the stencil module samples it.

pub mod poly;
mod wendland;

pub use wendland::{sphere_area_exact, Wendland};

use std::fmt;
use std::sync::Arc;

/// A radial profile r ↦ φ(r) on [0, ∞) with compact support.
pub trait RadialFunction: Send + Sync + fmt::Debug {
    /// φ(r) for r ≥ 0.
    fn value(&self, r: f64) -> f64;
    /// φ'(r) for r ≥ 0 (one-sided at r = 0).
    fn derivative(&self, r: f64) -> f64;
    /// (φ(r), φ'(r)) together; implementations share the common factors.
    fn value_and_derivative(&self, r: f64) -> (f64, f64) {
        (self.value(r), self.derivative(r))
    }
    /// Radius of the support: φ(r) = 0 for r ≥ support.
    fn support(&self) -> f64;
    /// Smoothness s of x ↦ φ(|x|) (it lies in C^s), when known.
    fn smoothness(&self) -> Option<usize>;
    /// A human-readable formula.
    fn describe(&self) -> String;
}

impl Kernel {
    /// The kernel's moments by composite Simpson on the radius (η is a piecewise
    /// polynomial; 40 000 intervals put the quadrature error far below printed digits):
    /// in 1-D ∫ x^j ζ(x) dx for j = 0 … order (odd ones vanish by symmetry), in n-D the
    /// radial moments ∫ |x|^(2j) ζ(x) dx for j = 0 … order/2, with the sphere's area from
    /// [`sphere_area_exact`].
    pub fn moments(&self) -> Vec<f64> {
        use num_traits::ToPrimitive;
        let n = self.dim();
        let r_max = self.support();
        let m = 40_000;
        let hq = r_max / m as f64;
        let radial = |power: i32| -> f64 {
            let f = |r: f64| r.powi(power + n as i32 - 1) * self.eta(r);
            let mut s = f(0.0) + f(r_max);
            for i in 1..m {
                s += if i % 2 == 1 { 4.0 } else { 2.0 } * f(i as f64 * hq);
            }
            s * hq / 3.0
        };
        if n == 1 {
            (0..=self.order())
                .map(|j| if j % 2 == 1 { 0.0 } else { 2.0 * radial(j as i32) })
                .collect()
        } else {
            let (q, k) = sphere_area_exact(n);
            let sphere = q.to_f64().expect("a finite rational") * std::f64::consts::PI.powi(k as i32);
            (0..=self.order() / 2).map(|j| sphere * radial(2 * j as i32)).collect()
        }
    }
}

/// What `kpde kernels` shows of a Wendland-based kernel: the base function, the combination,
/// order, support, smoothness and moments ([`Kernel::moments`]).
pub struct KernelReport {
    /// The kernel.
    pub kernel: Kernel,
    /// Its base function φ_{n,k}.
    pub base: Wendland,
    /// Its moments.
    pub moments: Vec<f64>,
}

impl KernelReport {
    /// The report of the order-`order` kernel from φ_{dim,k} with `scales` (None: the defaults).
    pub fn new(dim: usize, k: usize, order: usize, scales: Option<&[f64]>) -> Result<KernelReport, KernelError> {
        let kernel = match scales {
            Some(s) => Kernel::wendland_with_scales(dim, k, order, s)?,
            None => Kernel::wendland(dim, k, order)?,
        };
        Ok(KernelReport {
            moments: kernel.moments(),
            base: Wendland::new(dim, k),
            kernel,
        })
    }
}

impl fmt::Display for KernelReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (w, kernel) = (&self.base, &self.kernel);
        let n = kernel.dim();
        writeln!(
            f,
            "base          φ_{{{n},{}}}(r) = c·(1 − r)₊^{}·p(r), c = {:.12}",
            w.k(),
            w.exponent(),
            w.constant()
        )?;
        let coeffs: Vec<String> = w
            .polynomial()
            .iter()
            .enumerate()
            .map(|(i, c)| format!("{c}·r^{i}"))
            .collect();
        writeln!(f, "p(r)          {}", coeffs.join(" + "))?;
        writeln!(f, "kernel        {}", kernel.describe())?;
        writeln!(
            f,
            "order         {} (scales {:?}, weights {:?})",
            kernel.order(),
            kernel.scales(),
            kernel.weights()
        )?;
        writeln!(f, "support       |x| < {}", kernel.support())?;
        match kernel.smoothness() {
            Some(s) => writeln!(f, "smoothness    C^{s}")?,
            None => writeln!(f, "smoothness    (unknown)")?,
        }
        let moments: Vec<String> = self.moments.iter().map(|v| format!("{v:.3e}")).collect();
        if n == 1 {
            writeln!(
                f,
                "moments       ∫ x^j ζ(x) dx, j = 0 … {}: {}   (odd ones vanish by symmetry)",
                kernel.order(),
                moments.join(", ")
            )
        } else {
            writeln!(
                f,
                "moments       ∫ |x|^(2j) ζ(x) dx, j = 0 … {}: {}   (monomials of odd degree vanish by symmetry)",
                kernel.order() / 2,
                moments.join(", ")
            )
        }
    }
}

/// Default scales a_j of Proposition 5.1 for orders 2, 4, …, 10 (the paper's Table 2
/// extended with the same step): 1, 4/5, 3/5, 2/5, 1/5.
pub const DEFAULT_SCALES: [f64; 5] = [1.0, 0.8, 0.6, 0.4, 0.2];

/// Errors in choosing a kernel.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KernelError {
    /// The order must be even and at least 2.
    #[error("kernel order must be an even integer >= 2, got {order}")]
    BadOrder {
        /// The requested order.
        order: usize,
    },
    /// Default scales exist only up to order 10.
    #[error("no default scales for order {order} (defaults cover orders 2..=10); give {needed} scales explicitly")]
    NoDefaultScales {
        /// The requested order.
        order: usize,
        /// How many scales are needed (order / 2).
        needed: usize,
    },
    /// The number of scales fixes the order (order = 2 × number of scales).
    #[error("order {order} needs exactly {needed} scales, got {got}")]
    ScaleCount {
        /// The requested order.
        order: usize,
        /// How many are needed.
        needed: usize,
        /// How many were given.
        got: usize,
    },
    /// Scales must be positive and finite.
    #[error("kernel scale a_{index} = {value} must be positive and finite")]
    NonPositiveScale {
        /// Index of the scale.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// Scales must be pairwise distinct.
    #[error("kernel scales a_{i} = a_{j} = {value} must be pairwise distinct")]
    RepeatedScale {
        /// First index.
        i: usize,
        /// Second index.
        j: usize,
        /// The common value.
        value: f64,
    },
    /// Dimension must be at least 1.
    #[error("dimension must be at least 1")]
    BadDimension,
}

/// The weights λ_j of Proposition 5.1 for scales `a` in dimension `n`:
/// λ_j = a_j^{−n} ∏_{i≠j} a_i² / (a_i² − a_j²).
pub fn combination_weights(scales: &[f64], n: usize) -> Vec<f64> {
    (0..scales.len())
        .map(|j| {
            let aj2 = scales[j] * scales[j];
            let mut w = scales[j].powi(-(n as i32));
            for (i, &ai) in scales.iter().enumerate() {
                if i != j {
                    let ai2 = ai * ai;
                    w *= ai2 / (ai2 - aj2);
                }
            }
            w
        })
        .collect()
}

/// A radial kernel ζ(x) = η(|x|) on Rⁿ of order 2ℓ built from a base profile by
/// Proposition 5.1: η(r) = Σ_{j<ℓ} λ_j φ(r/a_j).
///
/// With one scale a_0 = 1 the kernel is the base function itself (order 2).
#[derive(Clone, Debug)]
pub struct Kernel {
    base: Arc<dyn RadialFunction>,
    dim: usize,
    scales: Vec<f64>,
    weights: Vec<f64>,
    support: f64,
}

impl Kernel {
    /// Combine `base` (normalised on R^`dim`) with the given scales.
    pub fn new(base: Arc<dyn RadialFunction>, dim: usize, scales: &[f64]) -> Result<Self, KernelError> {
        if dim == 0 {
            return Err(KernelError::BadDimension);
        }
        if scales.is_empty() {
            return Err(KernelError::BadOrder { order: 0 });
        }
        for (i, &a) in scales.iter().enumerate() {
            if !(a > 0.0 && a.is_finite()) {
                return Err(KernelError::NonPositiveScale { index: i, value: a });
            }
        }
        for i in 0..scales.len() {
            for j in i + 1..scales.len() {
                // Relative closeness: nearly equal scales make the weights explode.
                if (scales[i] - scales[j]).abs() <= 1e-12 * scales[i].max(scales[j]) {
                    return Err(KernelError::RepeatedScale { i, j, value: scales[i] });
                }
            }
        }
        Ok(Kernel {
            weights: combination_weights(scales, dim),
            support: scales.iter().cloned().fold(0.0, f64::max) * base.support(),
            base,
            dim,
            scales: scales.to_vec(),
        })
    }

    /// The Wendland-based kernel of the given order on Rⁿ: base φ_{n,k}, default scales.
    pub fn wendland(dim: usize, k: usize, order: usize) -> Result<Self, KernelError> {
        let scales = default_scales(order)?;
        Self::wendland_with_scales(dim, k, order, &scales)
    }

    /// The Wendland-based kernel with user-chosen scales (their number must be order / 2).
    pub fn wendland_with_scales(dim: usize, k: usize, order: usize, scales: &[f64]) -> Result<Self, KernelError> {
        check_order(order)?;
        if dim == 0 {
            return Err(KernelError::BadDimension);
        }
        if scales.len() != order / 2 {
            return Err(KernelError::ScaleCount {
                order,
                needed: order / 2,
                got: scales.len(),
            });
        }
        Self::new(Arc::new(Wendland::new(dim, k)), dim, scales)
    }

    /// Space dimension n.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Order 2ℓ (moments vanish up to degree 2ℓ − 1).
    pub fn order(&self) -> usize {
        2 * self.scales.len()
    }
    /// The scales a_j.
    pub fn scales(&self) -> &[f64] {
        &self.scales
    }
    /// The weights λ_j.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }
    /// The base profile.
    pub fn base(&self) -> &Arc<dyn RadialFunction> {
        &self.base
    }
    /// Support radius of η (for ε = 1).
    pub fn support(&self) -> f64 {
        self.support
    }
    /// Support radius of the combination's innermost term, φ(r / a_min) (for ε = 1): the
    /// finest scale the grid must sample.
    pub fn smallest_support(&self) -> f64 {
        self.scales.iter().cloned().fold(f64::INFINITY, f64::min) * self.base.support()
    }
    /// Smoothness of the base (the combination keeps it).
    pub fn smoothness(&self) -> Option<usize> {
        self.base.smoothness()
    }

    /// η(r).
    #[inline]
    pub fn eta(&self, r: f64) -> f64 {
        self.scales
            .iter()
            .zip(&self.weights)
            .map(|(&a, &l)| l * self.base.value(r / a))
            .sum()
    }

    /// η'(r).
    #[inline]
    pub fn eta_prime(&self, r: f64) -> f64 {
        self.scales
            .iter()
            .zip(&self.weights)
            .map(|(&a, &l)| l / a * self.base.derivative(r / a))
            .sum()
    }

    /// ζ(x) = η(|x|).
    pub fn zeta(&self, x: &[f64]) -> f64 {
        self.eta(norm(x))
    }

    /// ∇ζ(x) = η'(|x|) x / |x|, and 0 at x = 0, written into `out`.
    pub fn grad_zeta(&self, x: &[f64], out: &mut [f64]) {
        let r = norm(x);
        if r == 0.0 {
            out.iter_mut().for_each(|o| *o = 0.0);
            return;
        }
        let s = self.eta_prime(r) / r;
        for (o, &xi) in out.iter_mut().zip(x) {
            *o = s * xi;
        }
    }

    /// Scaled kernel ζ_ε(x) = ε^{−n} ζ(x/ε).
    pub fn zeta_eps(&self, x: &[f64], eps: f64) -> f64 {
        self.eta(norm(x) / eps) * eps.powi(-(self.dim as i32))
    }

    /// ∇ζ_ε(x) = ε^{−n−1} η'(|x|/ε) x/|x|.
    pub fn grad_zeta_eps(&self, x: &[f64], eps: f64, out: &mut [f64]) {
        let r = norm(x);
        if r == 0.0 {
            out.iter_mut().for_each(|o| *o = 0.0);
            return;
        }
        let s = self.eta_prime(r / eps) * eps.powi(-(self.dim as i32) - 1) / r;
        for (o, &xi) in out.iter_mut().zip(x) {
            *o = s * xi;
        }
    }

    /// Human-readable formula of η.
    pub fn describe(&self) -> String {
        let terms: Vec<String> = self
            .scales
            .iter()
            .zip(&self.weights)
            .map(|(a, l)| format!("{l:+.12}·φ(r/{a})"))
            .collect();
        format!("η(r) = {}  with {}", terms.join(" "), self.base.describe())
    }
}

fn check_order(order: usize) -> Result<(), KernelError> {
    if order < 2 || !order.is_multiple_of(2) {
        return Err(KernelError::BadOrder { order });
    }
    Ok(())
}

/// The default scales for an order (2 → `[1]`, 4 → `[1, 4/5]`, …, 10 → `[1, …, 1/5]`).
pub fn default_scales(order: usize) -> Result<Vec<f64>, KernelError> {
    check_order(order)?;
    let needed = order / 2;
    if needed > DEFAULT_SCALES.len() {
        return Err(KernelError::NoDefaultScales { order, needed });
    }
    Ok(DEFAULT_SCALES[..needed].to_vec())
}

/// Euclidean norm.
#[inline]
pub fn norm(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// A radial profile made of another profile with its argument scaled and its value
/// multiplied: r ↦ amplitude · φ(r / width). Used for initial data such as ψ(s) = δ⁻¹ η̃(|s|/δ).
#[derive(Clone, Debug)]
pub struct Scaled<F> {
    /// The inner profile.
    pub inner: F,
    /// Width δ.
    pub width: f64,
    /// Amplitude.
    pub amplitude: f64,
}

/// A kernel viewed as a radial profile (so kernels can be scaled and reused as data).
impl RadialFunction for Kernel {
    fn value(&self, r: f64) -> f64 {
        self.eta(r)
    }
    fn derivative(&self, r: f64) -> f64 {
        self.eta_prime(r)
    }
    fn value_and_derivative(&self, r: f64) -> (f64, f64) {
        let (mut v, mut d) = (0.0, 0.0);
        for (&a, &l) in self.scales.iter().zip(&self.weights) {
            let (pv, pd) = self.base.value_and_derivative(r / a);
            v += l * pv;
            d += l / a * pd;
        }
        (v, d)
    }
    fn support(&self) -> f64 {
        Kernel::support(self)
    }
    fn smoothness(&self) -> Option<usize> {
        Kernel::smoothness(self)
    }
    fn describe(&self) -> String {
        Kernel::describe(self)
    }
}

impl<F: RadialFunction> RadialFunction for Scaled<F> {
    fn value(&self, r: f64) -> f64 {
        self.amplitude * self.inner.value(r / self.width)
    }
    fn derivative(&self, r: f64) -> f64 {
        self.amplitude / self.width * self.inner.derivative(r / self.width)
    }
    fn value_and_derivative(&self, r: f64) -> (f64, f64) {
        let (v, d) = self.inner.value_and_derivative(r / self.width);
        (self.amplitude * v, self.amplitude / self.width * d)
    }
    fn support(&self) -> f64 {
        self.width * self.inner.support()
    }
    fn smoothness(&self) -> Option<usize> {
        self.inner.smoothness()
    }
    fn describe(&self) -> String {
        format!("{} · [{}](r / {})", self.amplitude, self.inner.describe(), self.width)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn order_four_weights_in_one_dimension_match_errata() {
        // errata §2: λ = (−16/9, 125/36) for a = (1, 4/5), n = 1 (Table 2's 125/26 is a typo).
        let w = combination_weights(&[1.0, 0.8], 1);
        approx::assert_relative_eq!(w[0], -16.0 / 9.0, max_relative = 1e-14);
        approx::assert_relative_eq!(w[1], 125.0 / 36.0, max_relative = 1e-14);
        // Table 2's order-6 row is right for n = 1.
        let w6 = combination_weights(&[1.0, 0.8, 0.6], 1);
        approx::assert_relative_eq!(w6[0], 1.0, max_relative = 1e-13);
        approx::assert_relative_eq!(w6[1], -125.0 / 28.0, max_relative = 1e-13);
        approx::assert_relative_eq!(w6[2], 125.0 / 21.0, max_relative = 1e-13);
    }

    #[test]
    fn weights_satisfy_the_moment_system() {
        // Σ λ_j a_j^{n+2i} = δ_{0i} for 0 ≤ i < ℓ, in several dimensions.
        for n in 1..=4 {
            let a = [1.0, 0.8, 0.6, 0.4];
            let w = combination_weights(&a, n);
            for i in 0..a.len() {
                let s: f64 = a.iter().zip(&w).map(|(aj, l)| l * aj.powi((n + 2 * i) as i32)).sum();
                let target = if i == 0 { 1.0 } else { 0.0 };
                assert!((s - target).abs() < 1e-11, "n={n} i={i} sum={s}");
            }
        }
    }

    #[test]
    fn bad_orders_and_scales_are_rejected() {
        assert_eq!(
            Kernel::wendland(1, 2, 3).unwrap_err(),
            KernelError::BadOrder { order: 3 }
        );
        assert_eq!(
            Kernel::wendland(1, 2, 0).unwrap_err(),
            KernelError::BadOrder { order: 0 }
        );
        assert!(matches!(
            Kernel::wendland(1, 2, 12),
            Err(KernelError::NoDefaultScales { .. })
        ));
        assert!(matches!(
            Kernel::wendland_with_scales(1, 2, 4, &[1.0, 1.0]),
            Err(KernelError::RepeatedScale { .. })
        ));
        assert!(matches!(
            Kernel::wendland_with_scales(1, 2, 4, &[1.0, -0.5]),
            Err(KernelError::NonPositiveScale { .. })
        ));
        assert!(matches!(
            Kernel::wendland_with_scales(1, 2, 6, &[1.0, 0.5]),
            Err(KernelError::ScaleCount { .. })
        ));
        // User scales beyond the defaults work.
        let k = Kernel::wendland_with_scales(1, 3, 12, &[1.0, 0.9, 0.8, 0.7, 0.6, 0.5]).unwrap();
        assert_eq!(k.order(), 12);
    }
}
