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
//! transforms (rustfft) along the others. Along those, a task gathers a group of adjacent
//! lines into a contiguous buffer and transforms them in one call; tasks are (outer block,
//! column group), so the outermost axis is parallel too. The padding is known to be zero,
//! so the forward transform skips the rows and lines that start there, and the inverse
//! skips those whose results fall outside the grid; each output's last-axis inverse
//! writes straight into its grid rows.
//!
//! In 1-D a line longer than one short transform is convolved in overlap-save pieces of a
//! power-of-two length instead ([`piece_length`]), side by side on the threads, and pieces
//! with no input above the skip threshold are not transformed (see `Pieces`).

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
    /// The transform of ρ.
    spec: Vec<C>,
    /// A product spec × kernel, transformed back along all axes but the last.
    work: Vec<C>,
    /// Transforms of w, g_0, …, g_{n−1}, scaled by 1/ΠL.
    kernels: Vec<Vec<C>>,
    /// In 1-D, the one padded row and the transforms' scratch, kept between calls: a row
    /// there is the whole grid, too large to allocate per call.
    line: Vec<f64>,
    scratch: Vec<C>,
    /// In 1-D, a second product, row and scratch: the two inverse transforms of [ρ] and
    /// ∂[ρ] run side by side on them (allocated at the first such call).
    second: Line1d,
    /// In 1-D, on a grid longer than one short transform: the overlap-save pieces.
    pieces: Option<Pieces>,
    /// Whether outputs whose window holds no input above the threshold are zero (1-D
    /// pieces only; see [`Pieces`]).
    skip_empty: bool,
    /// What that threshold is relative to (None: max|ρ_i|).
    skip_scale: Option<f64>,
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

/// The buffers of one 1-D inverse transform: the product spec × kernel, the real row it
/// transforms back to, and the transform's scratch.
#[derive(Default)]
struct Line1d {
    work: Vec<C>,
    line: Vec<f64>,
    scratch: Vec<C>,
}

/// `dst` = the grid's part of the 1-D inverse transform of spec × `k`, through the buffers
/// `work`, `line` and `scratch` (sized here).
fn inverse_1d(
    spec: &[C],
    k: &[C],
    c2r: &Arc<dyn ComplexToReal<f64>>,
    (work, line, scratch): (&mut Vec<C>, &mut Vec<f64>, &mut Vec<C>),
    dst: &mut [f64],
) {
    let last = c2r.len();
    work.resize(spec.len(), C::new(0.0, 0.0));
    line.resize(last, 0.0);
    scratch.resize(scratch.len().max(c2r.get_scratch_len()), C::new(0.0, 0.0));
    multiply(work, spec, k);
    zero_edge_imaginary(work, last);
    c2r.process_with_scratch(work, line, scratch)
        .expect("sizes match the plan");
    dst.copy_from_slice(&line[..dst.len()]);
}

/// `work` = spec × k, elementwise, on this thread.
fn product(work: &mut [C], spec: &[C], k: &[C]) {
    for ((w, s), k) in work.iter_mut().zip(spec).zip(k) {
        *w = s * k;
    }
}

/// `work` = spec × k, elementwise, in parallel pieces.
fn multiply(work: &mut [C], spec: &[C], k: &[C]) {
    work.par_chunks_mut(4096)
        .zip(spec.par_chunks(4096))
        .zip(k.par_chunks(4096))
        .for_each(|((w, s), k)| product(w, s, k));
}

/// `real` = the weights of output `out` (0: w, d + 1: g_d) on the periodic array of
/// shape `lens` (row-major), negative offsets wrapped to the far end of every axis.
fn place_weights(stencil: &Stencil, out: usize, lens: &[usize], real: &mut [f64]) {
    let rstr = strides(lens);
    real.iter_mut().for_each(|v| *v = 0.0);
    if out == 0 {
        real[0] = stencil.center();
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
        for (d, &l) in lens.iter().enumerate() {
            let l = l as i64;
            plus += (k[d].rem_euclid(l)) as usize * rstr[d];
            minus += ((-k[d]).rem_euclid(l)) as usize * rstr[d];
        }
        real[plus] += wk;
        real[minus] += sign * wk;
    }
}

/// A 1-D convolution in overlap-save pieces: outputs in runs of `b` points, each from one
/// transform of `p` = `b` + 2m points holding the run's inputs and m on either side. The
/// circular convolution of length `p` is the linear one at the run's outputs, since their
/// windows stay inside the piece.
///
/// Why: one transform of the whole line (half a million points and more at the paper's
/// finest h) runs on one thread, out of cache, at sizes with factors 3, 5 and 7; pieces of
/// a power of two run side by side in L2, and cost O(log p) per point instead of O(log L).
///
/// With the skip on, a piece counts the inputs of its window from the first to the last
/// above τ·max|ρ| (τ as the direct engine's skip): a piece with none is zero and not
/// transformed, and its outputs farther than m from them are zero, as the exact sum is. Without
/// the zeros, a piece's rounding noise (~1e-17 max|ρ|) would make its whole run look live
/// at the next stage, and f would run everywhere.
struct Pieces {
    m: usize,
    p: usize,
    b: usize,
    count: usize,
    n: usize,
    periodic: bool,
    r2c: Arc<dyn RealToComplex<f64>>,
    c2r: Arc<dyn ComplexToReal<f64>>,
    /// Transforms of w and g at length p, scaled by 1/p.
    kernels: [Vec<C>; 2],
}

/// One run of outputs: its index and its pieces of the values and the gradient, where wanted.
type Run<'a> = (usize, Option<&'a mut [f64]>, Option<&'a mut [f64]>);

/// The transform length of 1-D pieces for half-width `m`: the smallest power of two with
/// at least 15 outputs per 2m inputs of overlap, and at least 4096 points.
pub fn piece_length(m: usize) -> usize {
    (16 * (2 * m + 1)).max(4096).next_power_of_two()
}

/// The transform length of a whole axis of `n` points for half-width `m`: padded to a fast
/// size ≥ n + 2m, or exactly n on a periodic axis (the cost model charges the same).
pub(super) fn whole_length(n: usize, m: usize, periodic: bool) -> usize {
    if periodic {
        n
    } else {
        fast_size(n + 2 * m)
    }
}

/// How a 1-D line of `n` points is cut for half-width `m`: (piece length, pieces), or None
/// when the whole line's transform is not longer than one piece.
pub(super) fn piece_layout(n: usize, m: usize, periodic: bool) -> Option<(usize, usize)> {
    let p = piece_length(m);
    (whole_length(n, m, periodic) > p).then(|| (p, n.div_ceil(p - 2 * m)))
}

impl Pieces {
    /// Pieces for a line of `n` points ([`piece_layout`]), or None.
    fn new(stencil: &Stencil, n: usize, periodic: bool) -> Option<Pieces> {
        let m = stencil.half_width();
        let (p, count) = piece_layout(n, m, periodic)?;
        let b = p - 2 * m;
        let mut rp = RealFftPlanner::<f64>::new();
        let (r2c, c2r) = (rp.plan_fft_forward(p), rp.plan_fft_inverse(p));
        let mut scratch = r2c.make_scratch_vec();
        let kernels = [0usize, 1].map(|out| {
            let mut real = vec![0.0; p];
            place_weights(stencil, out, &[p], &mut real);
            let mut spec = r2c.make_output_vec();
            r2c.process_with_scratch(&mut real, &mut spec, &mut scratch)
                .expect("sizes match the plan");
            spec.iter().map(|c| c / p as f64).collect()
        });
        Some(Pieces {
            m,
            p,
            b,
            count,
            n,
            periodic,
            r2c,
            c2r,
            kernels,
        })
    }

    /// The requested outputs of `rho`. With `tiny`, a piece counts only the inputs from the
    /// first to the last above `tiny` in its window: with none it is zero and not
    /// transformed, and its outputs farther than m from them are zero.
    fn apply(&self, rho: &[f64], tiny: Option<f64>, values: Option<&mut [f64]>, grad: Option<&mut [f64]>) {
        let (m, p, b, n) = (self.m, self.p, self.b, self.n);
        let mut runs: Vec<Run<'_>> = (0..self.count).map(|s| (s, None, None)).collect();
        if let Some(v) = values {
            for (r, c) in runs.iter_mut().zip(v[..n].chunks_mut(b)) {
                r.1 = Some(c);
            }
        }
        if let Some(g) = grad {
            for (r, c) in runs.iter_mut().zip(g[..n].chunks_mut(b)) {
                r.2 = Some(c);
            }
        }
        runs.into_par_iter().for_each_init(
            || {
                (
                    vec![0.0; p],
                    self.r2c.make_output_vec(),
                    self.r2c.make_output_vec(),
                    vec![C::new(0.0, 0.0); self.r2c.get_scratch_len().max(self.c2r.get_scratch_len())],
                )
            },
            |(row, spec, work, scratch), (s, v, g)| {
                let len = v.as_deref().or(g.as_deref()).map_or(0, <[f64]>::len);
                // Outputs s·b .. s·b + len read the inputs s·b − m .. s·b + len + m: row[j]
                // holds input s·b − m + j (zero beyond the box, wrapped on a periodic line),
                // and zero beyond the window.
                let first = (s * b) as i64 - m as i64;
                let window = len + 2 * m;
                if self.periodic {
                    // Contiguous runs of the circle.
                    let mut j = 0;
                    while j < window {
                        let at = (first + j as i64).rem_euclid(n as i64) as usize;
                        let run = (n - at).min(window - j);
                        row[j..j + run].copy_from_slice(&rho[at..at + run]);
                        j += run;
                    }
                } else {
                    let lo = first.max(0) as usize;
                    let hi = (first + window as i64).min(n as i64) as usize;
                    let (a, z) = ((lo as i64 - first) as usize, (hi as i64 - first) as usize);
                    row[..a].fill(0.0);
                    row[a..z].copy_from_slice(&rho[lo..hi]);
                    row[z..window].fill(0.0);
                }
                row[window..].fill(0.0);
                let (jf, jl) = match tiny {
                    None => (0, window - 1),
                    Some(t) => {
                        let w = &row[..window];
                        match (w.iter().position(|x| x.abs() > t), w.iter().rposition(|x| x.abs() > t)) {
                            (Some(jf), Some(jl)) => (jf, jl),
                            _ => {
                                for out in [v, g].into_iter().flatten() {
                                    out.iter_mut().for_each(|x| *x = 0.0);
                                }
                                return;
                            }
                        }
                    }
                };
                row[..jf].fill(0.0);
                row[jl + 1..window].fill(0.0);
                self.r2c
                    .process_with_scratch(row, spec, scratch)
                    .expect("sizes match the plan");
                for (k, out) in [(0, v), (1, g)] {
                    let Some(out) = out else { continue };
                    product(work, spec, &self.kernels[k]);
                    zero_edge_imaginary(work, p);
                    self.c2r
                        .process_with_scratch(work, row, scratch)
                        .expect("sizes match the plan");
                    out.copy_from_slice(&row[m..m + len]);
                    if tiny.is_some() {
                        // Output i is row m + i; its window misses rows jf ..= jl when
                        // m + i + m < jf or i > jl.
                        for (i, x) in out.iter_mut().enumerate() {
                            if i + 2 * m < jf || i > jl {
                                *x = 0.0;
                            }
                        }
                    }
                }
            },
        );
    }
}

/// Lines transformed together by one task of [`axis_transform`]: 16 complex numbers are
/// four cache lines, so gathering a column group reads whole lines, and the group's
/// buffer (16 × L × 16 bytes) stays in L2 for any L up to a few thousand.
const GROUP: usize = 16;

/// A pointer shared by the tasks of one parallel loop, each touching its own elements.
#[derive(Clone, Copy)]
struct Shared(*mut C);
// SAFETY: the tasks of `axis_transform` read and write disjoint sets of elements (their own
// columns of their own outer block), so no element is accessed by two threads.
unsafe impl Send for Shared {}
unsafe impl Sync for Shared {}
impl Shared {
    fn get(self) -> *mut C {
        self.0
    }
}

fn strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1usize; shape.len()];
    for d in (0..shape.len().saturating_sub(1)).rev() {
        s[d] = s[d + 1] * shape[d + 1];
    }
    s
}

/// Whether index `q` of an array of shape `lens[..k]` (row-major) lies in the box
/// `shape[..k]`, and if so its row-major index in that box.
fn inside(q: usize, lens: &[usize], shape: &[usize]) -> Option<usize> {
    let mut rem = q;
    let mut idx = 0;
    let mut stride = 1;
    for d in (0..lens.len()).rev() {
        let i = rem % lens[d];
        rem /= lens[d];
        if i >= shape[d] {
            return None;
        }
        idx += i * stride;
        stride *= shape[d];
    }
    Some(idx)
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
                }
                whole_length(shape[d], m, grid.periodic(d))
            })
            .collect();
        // A long 1-D line goes in pieces: the whole line's buffers and weight transforms are
        // then never used, and not made.
        let pieces = if dim == 1 {
            Pieces::new(stencil, shape[0], grid.periodic(0))
        } else {
            None
        };

        let mut cshape = lens.clone();
        cshape[dim - 1] = lens[dim - 1] / 2 + 1;
        let rlen: usize = lens.iter().product();
        let clen: usize = if pieces.is_some() { 0 } else { cshape.iter().product() };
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
            spec: vec![C::new(0.0, 0.0); clen],
            work: vec![C::new(0.0, 0.0); clen],
            kernels: Vec::new(),
            line: Vec::new(),
            scratch: Vec::new(),
            second: Line1d::default(),
            pieces,
            skip_empty: false,
            skip_scale: None,
            r2c,
            c2r,
            fwd,
            inv,
        };
        if e.pieces.is_some() {
            return e;
        }
        // Weight arrays on the periodic grid, transformed once. Their negative offsets wrap
        // to the far end of every axis, so nothing is pruned here.
        let scale = 1.0 / rlen as f64;
        let last = e.lens[dim - 1];
        let mut real = vec![0.0; rlen];
        for out in 0..=dim {
            place_weights(stencil, out, &e.lens, &mut real);
            e.forward(false, |q, row| {
                row.copy_from_slice(&real[q * last..(q + 1) * last]);
                true
            });
            e.kernels.push(e.spec.iter().map(|c| c * scale).collect());
        }
        e
    }

    /// `spec` = the n-D transform of the padded real array whose row `q` (all axes but the
    /// last fixed, row-major over `lens`) `fill(q, row)` writes, returning false for a row
    /// of zeros (left unwritten). With `prune`, the rows outside the grid's box are taken
    /// to be zero, and so are the lines of the later transforms that start from them.
    fn forward(&mut self, prune: bool, fill: impl Fn(usize, &mut [f64]) -> bool + Sync) {
        let last = self.lens[self.dim - 1];
        let clast = self.cshape[self.dim - 1];
        let r2c = &self.r2c;
        if self.dim == 1 {
            self.line.resize(last, 0.0);
            self.scratch
                .resize(r2c.get_scratch_len().max(self.c2r.get_scratch_len()), C::new(0.0, 0.0));
            if fill(0, &mut self.line) {
                r2c.process_with_scratch(&mut self.line, &mut self.spec, &mut self.scratch)
                    .expect("sizes match the plan");
            } else {
                self.spec.iter_mut().for_each(|c| *c = C::new(0.0, 0.0));
            }
            return;
        }
        self.spec.par_chunks_mut(clast).enumerate().for_each_init(
            || (vec![0.0; last], r2c.make_scratch_vec()),
            |(row, scratch), (q, out)| {
                if fill(q, row) {
                    r2c.process_with_scratch(row, out, scratch)
                        .expect("sizes match the plan");
                } else {
                    out.iter_mut().for_each(|c| *c = C::new(0.0, 0.0));
                }
            },
        );
        let box_shape = if prune { Some(&self.shape[..]) } else { None };
        for a in (0..self.dim - 1).rev() {
            axis_transform(&mut self.spec, &self.cshape, a, &self.fwd[a], box_shape);
        }
    }

    /// `dst` = the grid's part of the inverse transform of spec × `kernel` (unscaled: the
    /// kernels carry 1/ΠL). Along every axis but the first, only lines that reach the grid
    /// are transformed. The product is a streaming pass of its own: formed inside the first
    /// axis's strided gather instead, it made the 3-D engine a quarter slower (measured with
    /// examples/fft_tuning).
    fn inverse_into(&mut self, kernel: usize, dst: &mut [f64]) {
        let dim = self.dim;
        let last = self.lens[dim - 1];
        let clast = self.cshape[dim - 1];
        let n_last = self.shape[dim - 1];
        let k = &self.kernels[kernel];
        if dim == 1 {
            let bufs = (&mut self.work, &mut self.line, &mut self.scratch);
            inverse_1d(&self.spec, k, &self.c2r, bufs, dst);
            return;
        }
        multiply(&mut self.work, &self.spec, k);
        for a in 0..dim - 1 {
            axis_transform(&mut self.work, &self.cshape, a, &self.inv[a], Some(&self.shape));
        }
        let (rows, row_lens, row_shape) = (&self.work[..], &self.cshape[..dim - 1], &self.shape[..dim - 1]);
        let row_of = |r: usize| -> usize {
            // Grid row r → row of the padded array (a grid row is always inside).
            let mut rem = r;
            let mut q = 0;
            let mut stride = 1;
            for d in (0..dim - 1).rev() {
                q += (rem % row_shape[d]) * stride;
                rem /= row_shape[d];
                stride *= row_lens[d];
            }
            q
        };
        let c2r = &self.c2r;
        dst.par_chunks_mut(n_last).enumerate().for_each_init(
            || (vec![C::new(0.0, 0.0); clast], vec![0.0; last], c2r.make_scratch_vec()),
            |(crow, rrow, scratch), (r, out)| {
                let q = row_of(r);
                crow.copy_from_slice(&rows[q * clast..(q + 1) * clast]);
                zero_edge_imaginary(crow, last);
                c2r.process_with_scratch(crow, rrow, scratch)
                    .expect("sizes match the plan");
                out.copy_from_slice(&rrow[..n_last]);
            },
        );
    }
}

/// The imaginary parts of the DC and (for an even length `last`) Nyquist terms of a row
/// about to go through c2r: rounding noise of a real signal's transform, which c2r insists
/// be zero.
fn zero_edge_imaginary(row: &mut [C], last: usize) {
    row[0].im = 0.0;
    if last.is_multiple_of(2) {
        let end = row.len() - 1;
        row[end].im = 0.0;
    }
}

/// Transform every line along axis `a` of the row-major complex array `data` of `shape`,
/// in place. With `box_shape`, lines whose indices on the axes before `a` lie outside the
/// box are left alone: they are zero (forward) or never read (inverse).
///
/// Tasks are (outer block, group of [`GROUP`] adjacent columns): a task gathers its lines
/// into a contiguous buffer, transforms them with one call and scatters them back, so the
/// strided reads take whole cache lines and the long axes are parallel too.
fn axis_transform(data: &mut [C], shape: &[usize], a: usize, fft: &Arc<dyn Fft<f64>>, box_shape: Option<&[usize]>) {
    let la = shape[a];
    let inner: usize = shape[a + 1..].iter().product();
    let outer: usize = shape[..a].iter().product();
    assert_eq!(data.len(), la * inner * outer);
    let blocks: Vec<usize> = (0..outer)
        .filter(|&o| box_shape.is_none_or(|b| inside(o, &shape[..a], &b[..a]).is_some()))
        .collect();
    let groups = inner.div_ceil(GROUP);
    let ptr = Shared(data.as_mut_ptr());
    (0..blocks.len() * groups).into_par_iter().for_each_init(
        || {
            (
                vec![C::new(0.0, 0.0); GROUP * la],
                vec![C::new(0.0, 0.0); fft.get_inplace_scratch_len()],
            )
        },
        |(buf, scratch), task| {
            let base = blocks[task / groups] * la * inner;
            let j0 = (task % groups) * GROUP;
            let width = GROUP.min(inner - j0);
            let p = ptr.get();
            // SAFETY: the task owns the elements base + i·inner + j0 + b (i < la, b < width):
            // distinct tasks have distinct (block, column group), hence disjoint elements,
            // all within data (base + (la − 1)·inner + inner ≤ outer·la·inner).
            for i in 0..la {
                let at = base + i * inner + j0;
                for b in 0..width {
                    buf[b * la + i] = unsafe { *p.add(at + b) };
                }
            }
            fft.process_with_scratch(&mut buf[..width * la], scratch);
            for i in 0..la {
                let at = base + i * inner + j0;
                for b in 0..width {
                    unsafe { *p.add(at + b) = buf[b * la + i] };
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
        let dim = self.dim;
        if let Some(pieces) = &self.pieces {
            // Inputs up to τ·max|ρ| count as zero for the skip, as in the direct engine.
            let tiny = self.skip_empty.then(|| {
                let max = self.skip_scale.unwrap_or_else(|| {
                    rho.par_iter()
                        .fold(|| 0.0f64, |a, &x| a.max(x.abs()))
                        .reduce(|| 0.0, f64::max)
                });
                super::direct::SKIP_THRESHOLD * max
            });
            let values = needs.values.then_some(values);
            let grad = needs.grad[0].then_some(grad);
            pieces.apply(rho, tiny, values, grad);
            return;
        }
        let n_last = self.shape[dim - 1];
        let (row_lens, row_shape) = (self.lens[..dim - 1].to_vec(), self.shape[..dim - 1].to_vec());
        self.forward(true, |q, row| match inside(q, &row_lens, &row_shape) {
            Some(r) => {
                row[..n_last].copy_from_slice(&rho[r * n_last..(r + 1) * n_last]);
                row[n_last..].iter_mut().for_each(|v| *v = 0.0);
                true
            }
            None => false,
        });
        if dim == 1 && needs.values && needs.grad[0] {
            // Each 1-D transform runs on one thread; the two inverses are independent, so
            // they run side by side (the same operations as one after the other).
            let (spec, c2r, kernels) = (&self.spec, &self.c2r, &self.kernels);
            let first = (&mut self.work, &mut self.line, &mut self.scratch);
            let Line1d { work, line, scratch } = &mut self.second;
            rayon::join(
                || inverse_1d(spec, &kernels[0], c2r, first, values),
                || inverse_1d(spec, &kernels[1], c2r, (work, line, scratch), &mut grad[..n]),
            );
            return;
        }
        for out in 0..=dim {
            let wanted = if out == 0 { needs.values } else { needs.grad[out - 1] };
            if !wanted {
                continue;
            }
            if out == 0 {
                self.inverse_into(0, values);
            } else {
                self.inverse_into(out, &mut grad[(out - 1) * n..out * n]);
            }
        }
    }

    fn name(&self) -> &'static str {
        "fft"
    }

    fn set_skip_empty(&mut self, on: bool) {
        self.skip_empty = on;
    }

    fn set_skip_scale(&mut self, scale: Option<f64>) {
        self.skip_scale = scale;
    }
}
