//! What `kpde kernels --eps-over-h R [--reproduce P]` shows of a grid stencil: its weights
//! on the offsets of the half stencil and its discrete moments, the plain sampled ones and,
//! with P, the reproducing ones beside them.

use super::reproduce::multi_indices;
use super::Stencil;
use std::fmt;

/// The discrete moments of a stencil for |α| < `degree`: for each α, the value stencil's
/// Σ_k w_k (−k h)^α / α! and each gradient stencil's Σ_k g_k (−k h)^α / α!, summed over
/// the full stencil (the centre and both offsets of every pair).
pub fn discrete_moments(st: &Stencil, degree: usize) -> Vec<(Vec<usize>, f64, Vec<f64>)> {
    let dim = st.dim();
    let h = st.h();
    multi_indices(dim, degree)
        .into_iter()
        .map(|alpha| {
            let mono = |k: &[i64], sign: f64| -> f64 {
                k.iter()
                    .zip(&alpha)
                    .map(|(&k, &a)| {
                        let fact: f64 = (1..=a).map(|i| i as f64).product();
                        (-sign * k as f64 * h).powi(a as i32) / fact
                    })
                    .product()
            };
            let zero = vec![0i64; dim];
            let mut v = st.center() * mono(&zero, 1.0);
            let mut g = vec![0.0; dim];
            for p in 0..st.pairs() {
                let k = st.offset(p);
                let (plus, minus) = (mono(k, 1.0), mono(k, -1.0));
                v += st.value_weight(p) * (plus + minus);
                for (d, gd) in g.iter_mut().enumerate() {
                    // g_{−k} = −g_k.
                    *gd += st.grad_weight(p)[d] * (plus - minus);
                }
            }
            (alpha, v, g)
        })
        .collect()
}

/// The plain and (with P > 0) the reproducing stencil of a kernel at one eps/h.
pub struct StencilReport {
    /// The sampled stencil.
    pub plain: Stencil,
    /// Its reproducing correction, when asked for.
    pub corrected: Option<Stencil>,
    /// Moments are listed for |α| < this degree.
    pub degree: usize,
}

impl fmt::Display for StencilReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let p = &self.plain;
        let dim = p.dim();
        writeln!(
            f,
            "grid stencil  eps = 1, h = {} (eps/h = {}): m = {}, {} taps",
            p.h(),
            p.eps() / p.h(),
            p.half_width(),
            p.taps()
        )?;
        if let Some(c) = self.corrected.as_ref().and_then(|s| s.correction()) {
            writeln!(f, "reproduce     {c}")?;
        }
        let both = self.corrected.as_ref();
        writeln!(
            f,
            "weights       offset k: w_k, g_k (plain){}",
            if both.is_some() {
                "   |   w_k, g_k (reproducing)"
            } else {
                ""
            }
        )?;
        let row = |st: &Stencil, q: Option<usize>| -> String {
            let (w, g) = match q {
                None => (st.center(), vec![0.0; dim]),
                Some(q) => (st.value_weight(q), st.grad_weight(q).to_vec()),
            };
            let g: Vec<String> = g.iter().map(|v| format!("{v:+.6e}")).collect();
            format!("{w:+.6e}, [{}]", g.join(", "))
        };
        let line = |k: String, q: Option<usize>| -> String {
            let mut s = format!("  {k:<12} {}", row(p, q));
            if let Some(c) = both {
                s += &format!("   |   {}", row(c, q));
            }
            s
        };
        writeln!(f, "{}", line(format!("{:?}", vec![0; dim]), None))?;
        for q in 0..p.pairs() {
            writeln!(f, "{}", line(format!("{:?}", p.offset(q)), Some(q)))?;
        }
        writeln!(
            f,
            "moments       Σ_k w_k (−kh)^α/α! (target δ_α0) and Σ_k g_k (−kh)^α/α! (target δ_α,e_d), |α| < {}; \
             odd α of w and even α of g vanish by symmetry and are left out",
            self.degree
        )?;
        let mp = discrete_moments(p, self.degree);
        let mc = both.map(|c| discrete_moments(c, self.degree));
        for (i, (alpha, v, g)) in mp.iter().enumerate() {
            let odd = alpha.iter().sum::<usize>() % 2 == 1;
            let pick = |v: f64, g: &[f64]| -> String {
                if odd {
                    let g: Vec<String> = g.iter().map(|x| format!("{x:+.3e}")).collect();
                    format!("g: [{}]", g.join(", "))
                } else {
                    format!("w: {v:+.3e}")
                }
            };
            let mut s = format!("  α = {:<10} plain {}", format!("{alpha:?}"), pick(*v, g));
            if let Some(mc) = &mc {
                s += &format!("   reproducing {}", pick(mc[i].1, &mc[i].2));
            }
            writeln!(f, "{s}")?;
        }
        Ok(())
    }
}
