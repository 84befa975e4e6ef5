//! Explicit Runge–Kutta time stepping: one engine for every [`Tableau`].
//!
//! The integrator knows nothing of kernels or grids; it advances any [`OdeSystem`].
//! All stage buffers are allocated when the integrator is built, so a step allocates
//! nothing.

mod tableau;

pub use tableau::Tableau;

use rayon::prelude::*;

/// A system of ODEs y' = F(t, y).
pub trait OdeSystem {
    /// Number of unknowns.
    fn len(&self) -> usize;
    /// True for a system without unknowns.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// `dydt = F(t, y)`.
    fn rhs_into(&mut self, t: f64, y: &[f64], dydt: &mut [f64]);
}

/// Chunk length for the parallel vector updates.
const CHUNK: usize = 16384;

/// An explicit Runge–Kutta integrator with its workspace.
///
/// After every [`step`](Self::step) the system has just been evaluated at the new
/// (t, y) — that evaluation is the first stage of the next step — so observers can read
/// whatever the system computed there (for the kernel scheme: the reconstruction \[ρ\]).
#[derive(Debug)]
pub struct Integrator {
    tableau: Tableau,
    t: f64,
    y: Vec<f64>,
    k: Vec<Vec<f64>>,
    stage: Vec<f64>,
    k1_valid: bool,
    steps: u64,
}

impl Integrator {
    /// Start at (t0, y0).
    pub fn new(tableau: Tableau, t0: f64, y0: Vec<f64>) -> Self {
        let n = y0.len();
        let s = tableau.stages();
        Integrator {
            tableau,
            t: t0,
            y: y0,
            k: (0..s).map(|_| vec![0.0; n]).collect(),
            stage: vec![0.0; n],
            k1_valid: false,
            steps: 0,
        }
    }

    /// Current time.
    pub fn t(&self) -> f64 {
        self.t
    }
    /// Current state.
    pub fn state(&self) -> &[f64] {
        &self.y
    }
    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// The tableau.
    pub fn tableau(&self) -> &Tableau {
        &self.tableau
    }

    /// Evaluate F at the current (t, y) if that has not been done yet.
    pub fn prime<S: OdeSystem + ?Sized>(&mut self, sys: &mut S) {
        if !self.k1_valid {
            sys.rhs_into(self.t, &self.y, &mut self.k[0]);
            self.k1_valid = true;
        }
    }

    /// Advance by `dt`, then evaluate F at the new point (first stage of the next step).
    pub fn step<S: OdeSystem + ?Sized>(&mut self, sys: &mut S, dt: f64) {
        self.prime(sys);
        let s = self.tableau.stages();
        for i in 1..s {
            combine(&mut self.stage, &self.y, dt, &self.tableau.a[i], &self.k[..i]);
            let ti = self.t + self.tableau.c[i] * dt;
            let (_, rest) = self.k.split_at_mut(i);
            sys.rhs_into(ti, &self.stage, &mut rest[0]);
        }
        combine(&mut self.stage, &self.y, dt, &self.tableau.b, &self.k);
        std::mem::swap(&mut self.y, &mut self.stage);
        self.t += dt;
        self.steps += 1;
        sys.rhs_into(self.t, &self.y, &mut self.k[0]);
        self.k1_valid = true;
    }
}

/// `out = y + dt Σ_j coef_j k_j` (terms with a zero coefficient skipped), in parallel.
fn combine(out: &mut [f64], y: &[f64], dt: f64, coef: &[f64], k: &[Vec<f64>]) {
    debug_assert_eq!(coef.len(), k.len());
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(c, chunk)| {
        let start = c * CHUNK;
        for (o, i) in chunk.iter_mut().zip(start..) {
            let mut acc = 0.0;
            for (a, kj) in coef.iter().zip(k) {
                if *a != 0.0 {
                    acc += a * kj[i];
                }
            }
            *o = y[i] + dt * acc;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Decay;
    impl OdeSystem for Decay {
        fn len(&self) -> usize {
            1
        }
        fn rhs_into(&mut self, _t: f64, y: &[f64], d: &mut [f64]) {
            d[0] = -y[0];
        }
    }

    #[test]
    fn euler_step_is_what_it_says() {
        let mut it = Integrator::new(Tableau::euler(), 0.0, vec![1.0]);
        it.step(&mut Decay, 0.1);
        assert_eq!(it.state()[0], 0.9);
        assert_eq!(it.steps(), 1);
    }
}
