//! Convolution by FFT: zero-padded linear convolution on the whole grid, circular along
//! periodic axes.
//!
//! With the weights w(k) = hⁿζ_ε(kh) and g(k) = hⁿ∇ζ_ε(kh) placed on a periodic array of
//! L_d ≥ n_d + 2m points per axis (negative offsets wrapped), \[ρ\] = w ⋆ ρ and ∇\[ρ\] = g ⋆ ρ are
//! products in Fourier space and no wrap-around reaches the grid. A periodic axis is not
//! padded: its length is exactly its N points, and the wrap-around is the periodic sum. One forward transform of
//! ρ per evaluation is shared by the n + 1 outputs; the weights' transforms are computed
//! once. The cost per evaluation is O(L log L) whatever m, against O(N mⁿ) for the direct
//! sum, so the FFT wins for wide stencils. Results agree with the direct engine to rounding
//! (~1e-15 relative to max|ρ|·Σ|w|; the direct sums are not reproduced bitwise).
//!
//! n-D transforms: a real-to-complex transform (realfft) along the last axis, then complex
//! transforms (rustfft) along the others, lines gathered into a buffer; rayon over lines.

use super::{ConvolutionEngine, Needs, Stencil};
use crate::grid::Grid;
use rayon::prelude::*;
use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

type C = Complex<f64>;

/// The smallest n' ≥ n whose prime factors are 2, 3, 5 and 7 (fast FFT sizes).
pub fn fast_size(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut r = m;
        for p in [2, 3, 5, 7] {
            while r.is_multiple_of(p) {
                r /= p;
            }
        }
        if r == 1 {
            return m;
        }
        m += 1;
    }
}

/// The FFT convolution engine.
pub struct FftEngine {
    dim: usize,
    shape: Vec<usize>,
    /// Padded (periodic) lengths per axis.
    lens: Vec<usize>,
    /// Complex array shape: lens with the last replaced by lens[last]/2 + 1.
    cshape: Vec<usize>,
    real: Vec<f64>,
    spec: Vec<C>,
    work: Vec<C>,
    /// Transforms of w, g_0, …, g_{n−1}, scaled by 1/ΠL.
    kernels: Vec<Vec<C>>,
    r2c: Arc<dyn RealToComplex<f64>>,
    c2r: Arc<dyn ComplexToReal<f64>>,
    fwd: Vec<Arc<dyn Fft<f64>>>,
    inv: Vec<Arc<dyn Fft<f64>>>,
}

impl std::fmt::Debug for FftEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FftEngine")
            .field("shape", &self.shape)
            .field("lens", &self.lens)
            .finish()
    }
}

fn strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1usize; shape.len()];
    for d in (0..shape.len().saturating_sub(1)).rev() {
        s[d] = s[d + 1] * shape[d + 1];
    }
    s
}

impl FftEngine {
    /// An engine for `stencil` on `grid`.
    pub fn new(grid: &Grid, stencil: &Stencil) -> Self {
        let dim = grid.dim();
        let m = stencil.half_width();
        let shape = grid.shape().to_vec();
        let lens: Vec<usize> = (0..dim)
            .map(|d| {
                if grid.periodic(d) {
                    assert!(2 * m < shape[d], "periodic axis {d}: the stencil wraps onto itself");
                    shape[d]
                } else {
                    fast_size(shape[d] + 2 * m)
                }
            })
            .collect();
        let mut cshape = lens.clone();
        cshape[dim - 1] = lens[dim - 1] / 2 + 1;
        let rlen: usize = lens.iter().product();
        let clen: usize = cshape.iter().product();
        let mut rp = RealFftPlanner::<f64>::new();
        let r2c = rp.plan_fft_forward(lens[dim - 1]);
        let c2r = rp.plan_fft_inverse(lens[dim - 1]);
        let mut cp = FftPlanner::<f64>::new();
        let fwd: Vec<_> = lens[..dim - 1].iter().map(|&l| cp.plan_fft_forward(l)).collect();
        let inv: Vec<_> = lens[..dim - 1].iter().map(|&l| cp.plan_fft_inverse(l)).collect();
        let mut e = FftEngine {
            dim,
            shape,
            lens,
            cshape,
            real: vec![0.0; rlen],
            spec: vec![C::new(0.0, 0.0); clen],
            work: vec![C::new(0.0, 0.0); clen],
            kernels: Vec::new(),
            r2c,
            c2r,
            fwd,
            inv,
        };
        // Weight arrays on the periodic grid, transformed once.
        let rstr = strides(&e.lens);
        let scale = 1.0 / rlen as f64;
        for out in 0..=dim {
            e.real.iter_mut().for_each(|v| *v = 0.0);
            if out == 0 {
                e.real[0] = stencil.center();
            }
            for p in 0..stencil.pairs() {
                let k = stencil.offset(p);
                let (wk, sign) = if out == 0 {
                    (stencil.value_weight(p), 1.0)
                } else {
                    (stencil.grad_weight(p)[out - 1], -1.0)
                };
                // k and −k: w is even, g is odd.
                let mut plus = 0;
                let mut minus = 0;
                for d in 0..dim {
                    let l = e.lens[d] as i64;
                    plus += (k[d].rem_euclid(l)) as usize * rstr[d];
                    minus += ((-k[d]).rem_euclid(l)) as usize * rstr[d];
                }
                e.real[plus] += wk;
                e.real[minus] += sign * wk;
            }
            e.forward();
            e.kernels.push(e.spec.iter().map(|c| c * scale).collect());
        }
        e
    }

    /// real → spec (n-D forward transform).
    fn forward(&mut self) {
        let last = self.lens[self.dim - 1];
        let clast = self.cshape[self.dim - 1];
        let r2c = &self.r2c;
        self.real
            .par_chunks_mut(last)
            .zip(self.spec.par_chunks_mut(clast))
            .for_each_init(
                || r2c.make_scratch_vec(),
                |scratch, (row, out)| {
                    r2c.process_with_scratch(row, out, scratch)
                        .expect("sizes match the plan");
                },
            );
        for a in (0..self.dim - 1).rev() {
            axis_transform(&mut self.spec, &self.cshape, a, &self.fwd[a]);
        }
    }

    /// work → real (n-D inverse transform, unscaled).
    fn inverse(&mut self) {
        for a in 0..self.dim - 1 {
            axis_transform(&mut self.work, &self.cshape, a, &self.inv[a]);
        }
        let last = self.lens[self.dim - 1];
        let clast = self.cshape[self.dim - 1];
        let c2r = &self.c2r;
        self.work
            .par_chunks_mut(clast)
            .zip(self.real.par_chunks_mut(last))
            .for_each_init(
                || c2r.make_scratch_vec(),
                |scratch, (row, out)| {
                    // The imaginary parts of the DC and Nyquist terms are rounding noise of a
                    // real signal's transform; c2r insists they be zero.
                    row[0].im = 0.0;
                    if last.is_multiple_of(2) {
                        row[clast - 1].im = 0.0;
                    }
                    c2r.process_with_scratch(row, out, scratch)
                        .expect("sizes match the plan");
                },
            );
    }

    /// Start, in the padded array, of grid row `r` (all axes but the last fixed).
    fn row_base(&self, r: usize, rstr: &[usize]) -> usize {
        let mut rem = r;
        let mut base = 0;
        for d in (0..self.dim - 1).rev() {
            base += (rem % self.shape[d]) * rstr[d];
            rem /= self.shape[d];
        }
        base
    }

    fn scatter_in(&mut self, rho: &[f64]) {
        self.real.iter_mut().for_each(|v| *v = 0.0);
        let rstr = strides(&self.lens);
        let n_last = self.shape[self.dim - 1];
        for r in 0..rho.len() / n_last {
            let base = self.row_base(r, &rstr);
            self.real[base..base + n_last].copy_from_slice(&rho[r * n_last..(r + 1) * n_last]);
        }
    }

    fn gather_out(&self, out: &mut [f64]) {
        let rstr = strides(&self.lens);
        let n_last = self.shape[self.dim - 1];
        for r in 0..out.len() / n_last {
            let base = self.row_base(r, &rstr);
            out[r * n_last..(r + 1) * n_last].copy_from_slice(&self.real[base..base + n_last]);
        }
    }
}

/// Transform every line of a row-major complex array along axis `a`.
fn axis_transform(data: &mut [C], shape: &[usize], a: usize, fft: &Arc<dyn Fft<f64>>) {
    let la = shape[a];
    let inner: usize = shape[a + 1..].iter().product();
    data.par_chunks_mut(la * inner).for_each_init(
        || {
            (
                vec![C::new(0.0, 0.0); la],
                vec![C::new(0.0, 0.0); fft.get_inplace_scratch_len()],
            )
        },
        |(line, scratch), block| {
            for j in 0..inner {
                for i in 0..la {
                    line[i] = block[i * inner + j];
                }
                fft.process_with_scratch(line, scratch);
                for i in 0..la {
                    block[i * inner + j] = line[i];
                }
            }
        },
    );
}

impl ConvolutionEngine for FftEngine {
    fn apply(&mut self, rho: &[f64], needs: &Needs, values: &mut [f64], grad: &mut [f64]) {
        let n: usize = self.shape.iter().product();
        assert_eq!(rho.len(), n);
        if needs.count() == 0 {
            return;
        }
        self.scatter_in(rho);
        self.forward();
        for out in 0..=self.dim {
            let wanted = if out == 0 { needs.values } else { needs.grad[out - 1] };
            if !wanted {
                continue;
            }
            let k = &self.kernels[out];
            self.work
                .par_iter_mut()
                .zip(self.spec.par_iter())
                .zip(k.par_iter())
                .for_each(|((w, s), k)| *w = s * k);
            self.inverse();
            if out == 0 {
                self.gather_out(values);
            } else {
                let d = out - 1;
                let mut tmp = std::mem::take(&mut self.work);
                // gather_out borrows self immutably; the output slice is separate.
                self.gather_out(&mut grad[d * n..(d + 1) * n]);
                std::mem::swap(&mut self.work, &mut tmp);
            }
        }
    }

    fn name(&self) -> &'static str {
        "fft"
    }
}
