//! Wendland's compactly supported radial functions φ_{n,k}, built exactly.
//!
//! Construction (method paper §5, Table 1, after Wendland 1995):
//! start from the truncated power (1 − r)₊^ℓ with ℓ = ⌊n/2⌋ + k + 1, then apply k times the
//! operator (Iφ)(r) = ∫_r^∞ t φ(t) dt. On [0, 1] every step is a polynomial, so the whole
//! construction is done in exact rational arithmetic ([`Poly`]). The result is
//! (1 − r)₊^{ℓ+k} p(r) for a polynomial p of degree k; it is C^{2k} as a radial function on
//! Rⁿ. Finally it is scaled so that ∫_{R^d} φ(|x|) dx = 1 (condition (5.18)), where d is the
//! dimension of the normalisation (normally d = n; the paper's initial data use the n = 2
//! shape normalised on the line, d = 1).

use super::poly::{horner, ipow, rational_to_f64, Poly};
use super::RadialFunction;
use num_bigint::BigInt;
use num_rational::BigRational;
use num_traits::{One, Zero};

/// The Wendland function φ_{n,k}(r) = c · (1 − r)₊^e · p(r), with e = ⌊n/2⌋ + 2k + 1.
#[derive(Clone, Debug)]
pub struct Wendland {
    n: usize,
    k: usize,
    norm_dim: usize,
    exponent: u32,
    primitive: Vec<BigInt>,
    c_rational: BigRational,
    pi_power: u32,
    // f64 forms used for evaluation.
    c: f64,
    p: Vec<f64>,
    dq: Vec<f64>,
}

/// Surface area of the unit sphere S^{d−1} ⊂ R^d, as `rational · π^{⌊d/2⌋}`.
///
/// ω_{d−1} = 2 π^{d/2} / Γ(d/2). For even d = 2m this is 2 π^m / (m − 1)!; for odd
/// d = 2m + 1 it is 2 · 4^m m! π^m / (2m)! (using Γ(m + ½) = (2m)! √π / (4^m m!)).
pub fn sphere_area_exact(d: usize) -> (BigRational, u32) {
    assert!(d >= 1, "dimension must be at least 1");
    let fact = |j: usize| -> BigInt { (1..=j).fold(BigInt::one(), |acc, i| acc * BigInt::from(i)) };
    let m = d / 2;
    if d.is_multiple_of(2) {
        (BigRational::new(BigInt::from(2), fact(m - 1)), m as u32)
    } else {
        let num = BigInt::from(2) * BigInt::from(4).pow(m as u32) * fact(m);
        (BigRational::new(num, fact(2 * m)), m as u32)
    }
}

impl Wendland {
    /// φ_{n,k} normalised on Rⁿ (the paper's Table 1).
    pub fn new(n: usize, k: usize) -> Self {
        Self::with_normalisation(n, k, n)
    }

    /// φ_{n,k}'s shape, normalised so that ∫_{R^d} φ(|x|) dx = 1 with d = `norm_dim`.
    pub fn with_normalisation(n: usize, k: usize, norm_dim: usize) -> Self {
        assert!(n >= 1 && norm_dim >= 1, "dimensions must be at least 1");
        let ell = (n / 2 + k + 1) as u32;
        let mut poly = Poly::one_minus_r_pow(ell);
        for _ in 0..k {
            // (Iφ)(r) = ∫_r^1 t φ(t) dt = A(1) − A(r) with A' = t φ(t).
            let a = poly.shift(1).antiderivative();
            let a1 = a.eval_exact(&BigRational::one());
            poly = Poly::constant(a1).add(&a.scale(&-BigRational::one()));
        }
        let exponent = ell + k as u32;
        let mut p = poly.clone();
        for _ in 0..exponent {
            p = p
                .div_one_minus_r()
                .expect("(1 - r) divides every iterate of the Wendland construction");
        }
        // Normalisation: ω_{d−1} ∫_0^1 φ(r) r^{d−1} dr = 1.
        let moment = poly
            .shift(norm_dim - 1)
            .antiderivative()
            .eval_exact(&BigRational::one());
        let (omega, pi_power) = sphere_area_exact(norm_dim);
        let scale = BigRational::one() / (omega * moment);
        let (content, primitive) = p.primitive_part();
        let c_rational = scale * content;
        let c = rational_to_f64(&c_rational) / std::f64::consts::PI.powi(pi_power as i32);
        let pf: Vec<f64> = primitive
            .iter()
            .map(|b| rational_to_f64(&BigRational::from_integer(b.clone())))
            .collect();
        // d/dr[(1 − r)^e p(r)] = (1 − r)^{e−1} [ −e p(r) + (1 − r) p'(r) ] =: (1 − r)^{e−1} q(r)
        let prim_poly = Poly::new(primitive.iter().map(|b| BigRational::from_integer(b.clone())).collect());
        let q = prim_poly
            .scale(&BigRational::from_integer(BigInt::from(-(exponent as i64))))
            .add(&prim_poly.derivative().mul(&Poly::from_ints(&[1, -1])));
        Wendland {
            n,
            k,
            norm_dim,
            exponent,
            primitive,
            c_rational,
            pi_power,
            c,
            p: pf,
            dq: q.to_f64(),
        }
    }

    /// The dimension n of the construction.
    pub fn n(&self) -> usize {
        self.n
    }
    /// The smoothness parameter k (φ_{n,k} ∈ C^{2k}).
    pub fn k(&self) -> usize {
        self.k
    }
    /// The dimension in which φ is normalised to unit integral.
    pub fn norm_dim(&self) -> usize {
        self.norm_dim
    }
    /// The exponent e of (1 − r)₊^e.
    pub fn exponent(&self) -> u32 {
        self.exponent
    }
    /// Integer coefficients of p (lowest degree first, coprime, leading coefficient > 0).
    pub fn polynomial(&self) -> &[BigInt] {
        &self.primitive
    }
    /// The constant c = `rational / π^power`; returns (rational, power).
    pub fn constant_exact(&self) -> (&BigRational, u32) {
        (&self.c_rational, self.pi_power)
    }
    /// The constant c as f64.
    pub fn constant(&self) -> f64 {
        self.c
    }
}

impl RadialFunction for Wendland {
    #[inline]
    fn value(&self, r: f64) -> f64 {
        if r >= 1.0 {
            return 0.0;
        }
        let r = r.abs();
        self.c * ipow(1.0 - r, self.exponent) * horner(&self.p, r)
    }

    #[inline]
    fn derivative(&self, r: f64) -> f64 {
        if r >= 1.0 {
            return 0.0;
        }
        let r = r.abs();
        self.c * ipow(1.0 - r, self.exponent - 1) * horner(&self.dq, r)
    }

    #[inline]
    fn value_and_derivative(&self, r: f64) -> (f64, f64) {
        if r >= 1.0 {
            return (0.0, 0.0);
        }
        let r = r.abs();
        let s = 1.0 - r;
        let common = self.c * ipow(s, self.exponent - 1);
        (common * s * horner(&self.p, r), common * horner(&self.dq, r))
    }

    fn support(&self) -> f64 {
        1.0
    }

    fn smoothness(&self) -> Option<usize> {
        Some(2 * self.k)
    }

    fn describe(&self) -> String {
        let (rat, pw) = self.constant_exact();
        let pi = match pw {
            0 => String::new(),
            1 => "·π⁻¹".to_string(),
            p => format!("·π^-{p}"),
        };
        let terms: Vec<String> = self
            .primitive
            .iter()
            .enumerate()
            .rev()
            .filter(|(_, c)| !c.is_zero())
            .map(|(i, c)| match i {
                0 => format!("{c}"),
                1 => format!("{c}r"),
                _ => format!("{c}r^{i}"),
            })
            .collect();
        format!(
            "φ_{{{},{}}}(r) = {}{} (1−r)₊^{} ({})",
            self.n,
            self.k,
            rat,
            pi,
            self.exponent,
            terms.join(" + ")
        )
    }
}
