//! Exact polynomial arithmetic over the rationals, used to build the Wendland functions
//! without rounding: every coefficient of φ_{n,k} is a rational number (times a power of π
//! coming from the normalisation), so they can be compared with the paper's Table 1 exactly.

use num_bigint::BigInt;
use num_rational::BigRational;
use num_traits::{One, Signed, ToPrimitive, Zero};

/// A polynomial Σ c_i r^i with exact rational coefficients, lowest degree first.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Poly {
    coeffs: Vec<BigRational>,
}

fn rat(n: i64) -> BigRational {
    BigRational::from_integer(BigInt::from(n))
}

impl Poly {
    /// The polynomial with the given coefficients (lowest degree first); trailing zeros removed.
    pub fn new(coeffs: Vec<BigRational>) -> Self {
        let mut p = Poly { coeffs };
        p.trim();
        p
    }

    /// The polynomial with small integer coefficients (lowest degree first).
    pub fn from_ints(coeffs: &[i64]) -> Self {
        Poly::new(coeffs.iter().map(|&c| rat(c)).collect())
    }

    /// The constant polynomial `c`.
    pub fn constant(c: BigRational) -> Self {
        Poly::new(vec![c])
    }

    /// `(1 − r)^p`, expanded by the binomial theorem.
    pub fn one_minus_r_pow(p: u32) -> Self {
        let mut out = Poly::from_ints(&[1]);
        let base = Poly::from_ints(&[1, -1]);
        for _ in 0..p {
            out = out.mul(&base);
        }
        out
    }

    fn trim(&mut self) {
        while self.coeffs.last().is_some_and(|c| c.is_zero()) {
            self.coeffs.pop();
        }
    }

    /// Coefficients, lowest degree first (empty for the zero polynomial).
    pub fn coeffs(&self) -> &[BigRational] {
        &self.coeffs
    }

    /// Degree; the zero polynomial reports 0.
    pub fn degree(&self) -> usize {
        self.coeffs.len().saturating_sub(1)
    }

    /// True for the zero polynomial.
    pub fn is_zero(&self) -> bool {
        self.coeffs.is_empty()
    }

    /// Product of two polynomials.
    pub fn mul(&self, other: &Poly) -> Poly {
        if self.is_zero() || other.is_zero() {
            return Poly::new(vec![]);
        }
        let mut c = vec![BigRational::zero(); self.coeffs.len() + other.coeffs.len() - 1];
        for (i, a) in self.coeffs.iter().enumerate() {
            for (j, b) in other.coeffs.iter().enumerate() {
                c[i + j] += a * b;
            }
        }
        Poly::new(c)
    }

    /// Sum of two polynomials.
    pub fn add(&self, other: &Poly) -> Poly {
        let len = self.coeffs.len().max(other.coeffs.len());
        let c = (0..len)
            .map(|i| {
                let a = self.coeffs.get(i).cloned().unwrap_or_else(BigRational::zero);
                let b = other.coeffs.get(i).cloned().unwrap_or_else(BigRational::zero);
                a + b
            })
            .collect();
        Poly::new(c)
    }

    /// Multiply every coefficient by `s`.
    pub fn scale(&self, s: &BigRational) -> Poly {
        Poly::new(self.coeffs.iter().map(|c| c * s).collect())
    }

    /// `r^k · p(r)`.
    pub fn shift(&self, k: usize) -> Poly {
        if self.is_zero() {
            return self.clone();
        }
        let mut c = vec![BigRational::zero(); k];
        c.extend(self.coeffs.iter().cloned());
        Poly::new(c)
    }

    /// The antiderivative vanishing at 0.
    pub fn antiderivative(&self) -> Poly {
        let mut c = vec![BigRational::zero()];
        for (i, a) in self.coeffs.iter().enumerate() {
            c.push(a / rat(i as i64 + 1));
        }
        Poly::new(c)
    }

    /// The derivative.
    pub fn derivative(&self) -> Poly {
        Poly::new(
            self.coeffs
                .iter()
                .enumerate()
                .skip(1)
                .map(|(i, a)| a * rat(i as i64))
                .collect(),
        )
    }

    /// Exact value at a rational point.
    pub fn eval_exact(&self, r: &BigRational) -> BigRational {
        let mut acc = BigRational::zero();
        for c in self.coeffs.iter().rev() {
            acc = acc * r + c;
        }
        acc
    }

    /// Divide by `(1 − r)`; returns `None` unless the division is exact (p(1) = 0).
    pub fn div_one_minus_r(&self) -> Option<Poly> {
        if self.is_zero() {
            return Some(self.clone());
        }
        if !self.eval_exact(&BigRational::one()).is_zero() {
            return None;
        }
        // Synthetic division by (r − 1), then negate: p = (r − 1) q = (1 − r)(−q).
        let n = self.coeffs.len();
        let mut q = vec![BigRational::zero(); n - 1];
        let mut carry = BigRational::zero();
        for i in (1..n).rev() {
            carry = &self.coeffs[i] + carry;
            q[i - 1] = -carry.clone();
        }
        Some(Poly::new(q))
    }

    /// Split into `content · primitive` where `primitive` has coprime integer coefficients and
    /// a positive leading coefficient (the convention of the paper's Table 1).
    pub fn primitive_part(&self) -> (BigRational, Vec<BigInt>) {
        if self.is_zero() {
            return (BigRational::zero(), vec![]);
        }
        // Common denominator, then gcd of numerators.
        let mut lcm = BigInt::one();
        for c in &self.coeffs {
            lcm = num_integer_lcm(&lcm, c.denom());
        }
        let ints: Vec<BigInt> = self
            .coeffs
            .iter()
            .map(|c| (c * BigRational::from_integer(lcm.clone())).to_integer())
            .collect();
        let mut g = BigInt::zero();
        for c in &ints {
            g = num_integer_gcd(&g, c);
        }
        if ints.last().is_some_and(|c| c.is_negative()) {
            g = -g;
        }
        let prim: Vec<BigInt> = ints.iter().map(|c| c / &g).collect();
        let content = BigRational::new(g, lcm);
        (content, prim)
    }

    /// Coefficients converted to f64 (lowest degree first).
    pub fn to_f64(&self) -> Vec<f64> {
        self.coeffs.iter().map(rational_to_f64).collect()
    }
}

/// Nearest f64 of a big rational (via its own conversion, which is correctly rounded
/// enough for our purposes: coefficients are compared to 1e-12 relative).
pub fn rational_to_f64(r: &BigRational) -> f64 {
    r.to_f64().unwrap_or(f64::NAN)
}

fn num_integer_gcd(a: &BigInt, b: &BigInt) -> BigInt {
    let (mut a, mut b) = (a.abs(), b.abs());
    while !b.is_zero() {
        let r = &a % &b;
        a = b;
        b = r;
    }
    a
}

fn num_integer_lcm(a: &BigInt, b: &BigInt) -> BigInt {
    if a.is_zero() || b.is_zero() {
        return BigInt::zero();
    }
    (a * b).abs() / num_integer_gcd(a, b)
}

/// x^n by repeated squaring (inline; `f64::powi` with a run-time exponent is a library call).
#[inline]
pub fn ipow(mut x: f64, mut n: u32) -> f64 {
    let mut acc = 1.0;
    while n > 0 {
        if n & 1 == 1 {
            acc *= x;
        }
        x *= x;
        n >>= 1;
    }
    acc
}

/// Horner evaluation of f64 coefficients (lowest degree first).
#[inline]
pub fn horner(coeffs: &[f64], r: f64) -> f64 {
    let mut acc = 0.0;
    for &c in coeffs.iter().rev() {
        acc = acc * r + c;
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn division_by_one_minus_r_roundtrips() {
        let p = Poly::from_ints(&[3, 18, 35]);
        let q = p.mul(&Poly::one_minus_r_pow(4));
        let mut back = q.clone();
        for _ in 0..4 {
            back = back.div_one_minus_r().expect("exact division");
        }
        assert_eq!(back, p);
        assert!(p.div_one_minus_r().is_none(), "p(1) != 0 must not divide");
    }

    #[test]
    fn primitive_part_matches_hand_computation() {
        // 6/5 r^2 + 3/10 r + 3/5 = 3/10 (4 r^2 + r + 2)
        let p = Poly::new(vec![
            BigRational::new(3.into(), 5.into()),
            BigRational::new(3.into(), 10.into()),
            BigRational::new(6.into(), 5.into()),
        ]);
        let (c, prim) = p.primitive_part();
        assert_eq!(c, BigRational::new(3.into(), 10.into()));
        assert_eq!(prim, vec![BigInt::from(2), BigInt::from(1), BigInt::from(4)]);
    }

    #[test]
    fn antiderivative_and_derivative_are_inverse() {
        let p = Poly::from_ints(&[1, -2, 5, 7]);
        assert_eq!(p.antiderivative().derivative(), p);
    }
}
