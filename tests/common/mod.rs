//! Helpers shared by the integration tests: independent quadrature and test problems.
#![allow(dead_code)]

/// (P_n(z), P_{n−1}(z)) by the three-term recurrence.
fn legendre(n: usize, z: f64) -> (f64, f64) {
    let (mut p0, mut p1) = (1.0, z);
    for k in 2..=n {
        let p2 = ((2 * k - 1) as f64 * z * p1 - (k - 1) as f64 * p0) / k as f64;
        p0 = p1;
        p1 = p2;
    }
    (p1, p0)
}

/// Gauss–Legendre nodes and weights on [−1, 1] (Newton iteration on P_n, the textbook way;
/// independent of anything in kpde).
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    for i in 0..n {
        let mut z = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        for _ in 0..100 {
            let (pn, pm) = legendre(n, z);
            let dz = pn / (n as f64 * (z * pn - pm) / (z * z - 1.0));
            z -= dz;
            if dz.abs() < 1e-16 {
                break;
            }
        }
        let (pn, pm) = legendre(n, z);
        let dp = n as f64 * (z * pn - pm) / (z * z - 1.0);
        x[i] = z;
        w[i] = 2.0 / ((1.0 - z * z) * dp * dp);
    }
    (x, w)
}

/// Composite Gauss–Legendre rule on [a, b] split at `breaks` (sorted, inside [a, b]).
pub fn composite_rule(a: f64, b: f64, breaks: &[f64], order: usize) -> Vec<(f64, f64)> {
    let (gx, gw) = gauss_legendre(order);
    let mut pts = vec![a];
    pts.extend(breaks.iter().copied().filter(|&p| p > a && p < b));
    pts.push(b);
    let mut out = Vec::new();
    for s in pts.windows(2) {
        let (lo, hi) = (s[0], s[1]);
        let half = 0.5 * (hi - lo);
        let mid = 0.5 * (hi + lo);
        for (x, w) in gx.iter().zip(&gw) {
            out.push((mid + half * x, half * w));
        }
    }
    out
}

/// A small deterministic RNG (SplitMix64), so test data never depends on a crate's stream.
pub struct SplitMix(pub u64);
impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// Whether a test may run its `name` ("avx512" or "avx2") instruction-set path: `available`
/// says whether this CPU has it. A path the CPU lacks is skipped with a line saying so,
/// unless `KPDE_REQUIRE_ISA` names it (`avx512`, `avx2`, or both separated by commas), which
/// makes the skip a failure: CI on a host that must test a path cannot pass without it.
pub fn isa_runs(name: &str, available: bool) -> bool {
    if available {
        return true;
    }
    let required = std::env::var("KPDE_REQUIRE_ISA").unwrap_or_default();
    if required.split(',').any(|r| r.trim().eq_ignore_ascii_case(name)) {
        panic!("KPDE_REQUIRE_ISA={required} asks for the {name} path, but this CPU does not run it");
    }
    println!("skipped: the {name} path (not on this CPU)");
    false
}
