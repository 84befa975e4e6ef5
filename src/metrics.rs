// NaN-aware comparisons (`!(a <= b)` is true for NaN) are deliberate in this module.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
//! Norms and error measures.
//!
//! The error the method paper tabulates (errata §4) is that of the *reconstruction*
//! [ρ^{εh}](t, x_i) = hⁿ Σ_j ρ_j ζ_ε(x_i − x_j), taken uniformly over all time steps
//! t_n ∈ (0, T] and grid points:
//!
//! ```text
//! linf_error = max_n max_i | ρ(t_n, x_i) − [ρ^{εh}](t_n, x_i) |
//! ```
//!
//! The coefficient error max |ρ(t_n, x_i) − ρ_i| and the errors at t = T alone are
//! different quantities; they are reported beside it under their own names.

/// Discrete L∞ norm max_i |v_i|.
pub fn linf(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// Discrete L_{2,h} norm (2.8): (hⁿ Σ_i v_i²)^{1/2}.
pub fn l2h(v: &[f64], h: f64, dim: usize) -> f64 {
    (h.powi(dim as i32) * v.iter().map(|x| x * x).sum::<f64>()).sqrt()
}

/// Observed orders log(e_i/e_{i+1}) / log(s_i/s_{i+1}) between successive refinements of a
/// parameter s (e.g. ε or dt).
pub fn observed_orders(params: &[f64], errors: &[f64]) -> Vec<f64> {
    params
        .windows(2)
        .zip(errors.windows(2))
        .map(|(s, e)| (e[0] / e[1]).ln() / (s[0] / s[1]).ln())
        .collect()
}

/// The errors of a finished run against the exact solution.
#[derive(Clone, Debug, PartialEq)]
pub struct ErrorReport {
    /// The paper's error: max over steps t_n ∈ (0, T] and points of |ρ − \[ρ^{εh}\]|.
    pub linf_error: f64,
    /// Time at which `linf_error` was attained.
    pub linf_error_t: f64,
    /// Grid point (coordinates) at which `linf_error` was attained.
    pub linf_error_x: Vec<f64>,
    /// max over steps and points of |ρ(t_n, x_i) − ρ_i| (coefficients, not reconstruction).
    pub linf_coef_error: f64,
    /// max_i |ρ(T, x_i) − [ρ^{εh}](T, x_i)|.
    pub linf_error_final: f64,
    /// (hⁿ Σ_i |ρ(T, x_i) − [ρ^{εh}](T, x_i)|²)^{1/2}.
    pub l2_error_final: f64,
    /// max_i |ρ(T, x_i) − ρ_i(T)|.
    pub linf_coef_error_final: f64,
    /// (hⁿ Σ_i |ρ(T, x_i) − ρ_i(T)|²)^{1/2}.
    pub l2_coef_error_final: f64,
}

/// Accumulates the uniform-in-time maxima while stepping (nothing of the history is kept).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ErrorTracker {
    max_recon: f64,
    max_recon_t: f64,
    max_recon_index: usize,
    max_coef: f64,
    last: Option<StepErrors>,
}

/// Whether the error `v` replaces the running maximum `max`: when it is larger or NaN
/// (`!(v <= max)` is true for NaN), unless `max` is NaN already (every comparison with it is
/// false, which would let the next value replace it). So a NaN, once met, stays.
fn replaces(v: f64, max: f64) -> bool {
    !(v <= max) && !max.is_nan()
}

/// Errors at one time.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepErrors {
    /// Time.
    pub t: f64,
    /// max |exact − reconstruction| and its index.
    pub linf_recon: f64,
    /// Index of that maximum.
    pub linf_recon_index: usize,
    /// max |exact − coefficients|.
    pub linf_coef: f64,
    /// Σ |exact − reconstruction|² (unweighted).
    pub sum_sq_recon: f64,
    /// Σ |exact − coefficients|² (unweighted).
    pub sum_sq_coef: f64,
    /// The sums were not computed ([`maxima_of`](Self::maxima_of)); they are 0 then. (They
    /// are kept finite so that a checkpoint's JSON holds numbers; one written before this
    /// flag existed had the sums, and reads as false.)
    #[serde(default)]
    pub sums_skipped: bool,
}

impl StepErrors {
    /// Errors of a chunk of points starting at flat index `offset`.
    pub fn of(t: f64, offset: usize, exact: &[f64], recon: &[f64], coef: &[f64]) -> Self {
        Self::by_runs(t, offset, false, exact, recon, coef, |s, at, e, r, c| {
            // Where all three are ±0 every error is +0: the maxima stay (0 ≤ any maximum),
            // and adding +0·+0 leaves the sums as they are, bit for bit. Such runs (outside
            // a compactly supported solution) are only scanned.
            if !(crate::scan::all_zero(e) && crate::scan::all_zero(r) && crate::scan::all_zero(c)) {
                s.add_run(at, e, r, c);
            }
        })
    }

    /// [`of`](Self::of) without the sums of squares, which only the last step's report
    /// reads: the maxima and the index of the first maximum are bitwise those of `of`
    /// (a maximum does not depend on the order it is taken in); the sums are left at 0 and
    /// flagged as not computed (`sums_skipped`). The loop has no dependency from one point
    /// to the next, so it runs in vector lanes; a run holding a NaN error takes the
    /// sequential loop.
    pub fn maxima_of(t: f64, offset: usize, exact: &[f64], recon: &[f64], coef: &[f64]) -> Self {
        Self::by_runs(t, offset, true, exact, recon, coef, Self::max_run)
    }

    /// Errors from nothing, then `run(errors, first index, exact, recon, coef)` over
    /// consecutive runs of up to 256 points, in order.
    fn by_runs(
        t: f64,
        offset: usize,
        sums_skipped: bool,
        exact: &[f64],
        recon: &[f64],
        coef: &[f64],
        mut run: impl FnMut(&mut Self, usize, &[f64], &[f64], &[f64]),
    ) -> Self {
        let mut s = StepErrors {
            t,
            linf_recon_index: offset,
            sums_skipped,
            ..Default::default()
        };
        const RUN: usize = 256;
        let n = exact.len().min(recon.len()).min(coef.len());
        for at in (0..n).step_by(RUN) {
            let end = (at + RUN).min(n);
            run(&mut s, offset + at, &exact[at..end], &recon[at..end], &coef[at..end]);
        }
        s
    }

    /// The maxima of [`add_run`](Self::add_run) over one run, in lanes.
    fn max_run(&mut self, offset: usize, exact: &[f64], recon: &[f64], coef: &[f64]) {
        const L: usize = crate::scan::LANES;
        // Lane maxima from +0 (a NaN error leaves its lane as it was and sets `nan`).
        let (mut mr, mut mc, mut nan) = ([0.0f64; L], [0.0f64; L], [false; L]);
        let n = exact.len();
        let lanes = n / L * L;
        for i in (0..lanes).step_by(L) {
            for k in 0..L {
                let dr = (exact[i + k] - recon[i + k]).abs();
                let dc = (exact[i + k] - coef[i + k]).abs();
                mr[k] = if dr > mr[k] { dr } else { mr[k] };
                mc[k] = if dc > mc[k] { dc } else { mc[k] };
                nan[k] |= dr.is_nan() | dc.is_nan();
            }
        }
        for i in lanes..n {
            let dr = (exact[i] - recon[i]).abs();
            let dc = (exact[i] - coef[i]).abs();
            mr[0] = if dr > mr[0] { dr } else { mr[0] };
            mc[0] = if dc > mc[0] { dc } else { mc[0] };
            nan[0] |= dr.is_nan() | dc.is_nan();
        }
        if nan.iter().any(|&b| b) {
            // The sequential rule (a NaN stays, with the first NaN's index) on this run; the
            // sums it adds are dropped (not computed here, and kept finite).
            let (sr, sc) = (self.sum_sq_recon, self.sum_sq_coef);
            self.add_run(offset, exact, recon, coef);
            (self.sum_sq_recon, self.sum_sq_coef) = (sr, sc);
            return;
        }
        let run_r = mr.iter().fold(0.0f64, |a, &b| if b > a { b } else { a });
        let run_c = mc.iter().fold(0.0f64, |a, &b| if b > a { b } else { a });
        // Without NaNs the sequential loop ends at the larger of the two maxima, and its
        // index moves to the run's first point with the run's maximum only if that is larger.
        if replaces(run_r, self.linf_recon) {
            self.linf_recon = run_r;
            let first = (0..n)
                .find(|&i| (exact[i] - recon[i]).abs() == run_r)
                .expect("the maximum of a run is one of its values");
            self.linf_recon_index = offset + first;
        }
        if replaces(run_c, self.linf_coef) {
            self.linf_coef = run_c;
        }
    }

    /// The sequential loop of [`of`](Self::of) over one run of points from `offset` on.
    fn add_run(&mut self, offset: usize, exact: &[f64], recon: &[f64], coef: &[f64]) {
        let s = self;
        for (i, ((&e, &r), &c)) in exact.iter().zip(recon).zip(coef).enumerate() {
            let dr = (e - r).abs();
            let dc = (e - c).abs();
            // A NaN can never hide behind a smaller error, and its index is the first NaN's.
            if replaces(dr, s.linf_recon) {
                s.linf_recon = dr;
                s.linf_recon_index = offset + i;
            }
            if replaces(dc, s.linf_coef) {
                s.linf_coef = dc;
            }
            s.sum_sq_recon += dr * dr;
            s.sum_sq_coef += dc * dc;
        }
    }

    /// Combine the errors of two disjoint chunks at the same time.
    pub fn merge(self, other: Self) -> Self {
        let (linf_recon, linf_recon_index) = if replaces(other.linf_recon, self.linf_recon) {
            (other.linf_recon, other.linf_recon_index)
        } else {
            (self.linf_recon, self.linf_recon_index)
        };
        StepErrors {
            t: self.t,
            linf_recon,
            linf_recon_index,
            linf_coef: if replaces(other.linf_coef, self.linf_coef) {
                other.linf_coef
            } else {
                self.linf_coef
            },
            sum_sq_recon: self.sum_sq_recon + other.sum_sq_recon,
            sum_sq_coef: self.sum_sq_coef + other.sum_sq_coef,
            sums_skipped: self.sums_skipped || other.sums_skipped,
        }
    }
}

impl ErrorTracker {
    /// A tracker with nothing observed.
    pub fn new() -> Self {
        Self::default()
    }

    /// Record the errors of one time step.
    pub fn record(&mut self, e: StepErrors) {
        if replaces(e.linf_recon, self.max_recon) {
            self.max_recon = e.linf_recon;
            self.max_recon_t = e.t;
            self.max_recon_index = e.linf_recon_index;
        }
        if replaces(e.linf_coef, self.max_coef) {
            self.max_coef = e.linf_coef;
        }
        self.last = Some(e);
    }

    /// The errors of the most recent step.
    pub fn last(&self) -> Option<&StepErrors> {
        self.last.as_ref()
    }

    /// The report; `point` maps a flat index to its coordinates, `hn` is hⁿ.
    pub fn report(&self, hn: f64, point: impl Fn(usize) -> Vec<f64>) -> Option<ErrorReport> {
        let last = self.last?;
        // The time loop computes the sums at its last step; a report after a step without
        // them would show NaN, never a wrong figure.
        debug_assert!(!last.sums_skipped, "the last step's errors lack their sums");
        let l2 = |sum: f64| if last.sums_skipped { f64::NAN } else { (hn * sum).sqrt() };
        Some(ErrorReport {
            linf_error: self.max_recon,
            linf_error_t: self.max_recon_t,
            linf_error_x: point(self.max_recon_index),
            linf_coef_error: self.max_coef,
            linf_error_final: last.linf_recon,
            l2_error_final: l2(last.sum_sq_recon),
            linf_coef_error_final: last.linf_coef,
            l2_coef_error_final: l2(last.sum_sq_coef),
        })
    }
}

/// The exponent ν with v = 2^ν, if v is a power of two.
pub fn power_of_two(v: f64) -> Option<i32> {
    let k = v.log2().round();
    ((2f64.powi(k as i32) - v).abs() <= 1e-12 * v).then_some(k as i32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn norms_by_hand() {
        assert_eq!(linf(&[1.0, -3.0, 2.0]), 3.0);
        // h = 0.5 in 2-D: hⁿ = 0.25; Σ v² = 4 → sqrt(1) = 1.
        assert_eq!(l2h(&[1.0, 1.0, 1.0, 1.0], 0.5, 2), 1.0);
    }

    #[test]
    fn observed_order_of_a_power_law() {
        let s = [0.1, 0.05, 0.025];
        let e: Vec<f64> = s.iter().map(|x: &f64| 3.0 * x.powf(2.5)).collect();
        for o in observed_orders(&s, &e) {
            assert!((o - 2.5).abs() < 1e-12);
        }
    }

    /// A NaN anywhere in a chunk, followed by finite errors or zero runs, stays the chunk's
    /// maximum with its own index; merged chunks and the tracker keep it too. (Before the
    /// NaN rule held only for a NaN at the end: the next value replaced it.)
    #[test]
    fn a_nan_stays_where_it_is_followed_by_other_points() {
        let n = 1000;
        for at in [0, 1, 255, 256, 700, n - 1] {
            let mut exact = vec![0.0; n];
            exact[(at + 300) % n] = 0.25;
            exact[at] = f64::NAN;
            let zero = vec![0.0; n];
            let e = StepErrors::of(0.5, 10, &exact, &zero, &zero);
            assert!(e.linf_recon.is_nan() && e.linf_coef.is_nan(), "NaN at {at}: {e:?}");
            assert_eq!(e.linf_recon_index, 10 + at);
            let other = StepErrors::of(0.5, 2000, &[1.0, 0.0], &[0.0, 0.0], &[0.0, 0.0]);
            for m in [e.merge(other), other.merge(e)] {
                assert!(m.linf_recon.is_nan() && m.linf_coef.is_nan() && m.linf_recon_index == 10 + at);
            }
            let mut t = ErrorTracker::new();
            t.record(e);
            t.record(other);
            let r = t.report(1.0, |_| vec![]).unwrap();
            assert!(r.linf_error.is_nan() && r.linf_coef_error.is_nan());
        }
    }

    /// The zero runs `of` skips leave every figure as the loop over all points has it.
    #[test]
    fn skipped_zero_runs_change_no_bit() {
        let n = 3000;
        let mut exact = vec![0.0; n];
        let mut recon = vec![-0.0; n];
        let mut coef = vec![0.0; n];
        // A coefficient alone non-zero (exact and [ρ] zero there): not a zero run.
        coef[1500] = 0.125;
        for i in (700..1100).chain(2500..2600) {
            exact[i] = ((i as f64) * 0.37).sin();
            recon[i] = exact[i] * (1.0 + 1e-3 * (i as f64).cos());
        }
        let got = StepErrors::of(0.0, 5, &exact, &recon, &coef);
        let mut want = StepErrors {
            linf_recon_index: 5,
            ..Default::default()
        };
        want.add_run(5, &exact, &recon, &coef);
        assert_eq!(
            (got.linf_recon.to_bits(), got.linf_recon_index, got.linf_coef.to_bits()),
            (
                want.linf_recon.to_bits(),
                want.linf_recon_index,
                want.linf_coef.to_bits()
            )
        );
        assert_eq!(
            (got.sum_sq_recon.to_bits(), got.sum_sq_coef.to_bits()),
            (want.sum_sq_recon.to_bits(), want.sum_sq_coef.to_bits())
        );
    }

    /// `maxima_of` against `of` (the sequential loop): the same maxima and index, bit for
    /// bit, on data with ties, zeros of both signs, infinities and NaNs, over chunk
    /// boundaries and lane remainders; its sums are flagged as not computed.
    #[test]
    fn maxima_match_the_sequential_loop() {
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        let specials = [0.0, -0.0, 0.5, -0.5, 1.0, f64::INFINITY, f64::NEG_INFINITY, f64::NAN];
        for case in 0..400 {
            let n = [1, 7, 8, 9, 255, 256, 257, 1000][case % 8];
            let mut v = |_| -> f64 {
                let r = next();
                match r % 16 {
                    // Mostly zeros and a few repeated values, so that ties are common.
                    0..=6 => 0.0,
                    7..=11 => specials[(r >> 8) as usize % 5],
                    12 if case % 3 == 0 => specials[5 + (r >> 8) as usize % 3],
                    _ => ((r >> 11) as f64 / (1u64 << 53) as f64) - 0.5,
                }
            };
            let exact: Vec<f64> = (0..n).map(&mut v).collect();
            let recon: Vec<f64> = (0..n).map(&mut v).collect();
            let coef: Vec<f64> = (0..n).map(&mut v).collect();
            let off = case * 3;
            let want = StepErrors::of(0.25, off, &exact, &recon, &coef);
            let got = StepErrors::maxima_of(0.25, off, &exact, &recon, &coef);
            assert_eq!(
                (got.linf_recon.to_bits(), got.linf_recon_index, got.linf_coef.to_bits()),
                (
                    want.linf_recon.to_bits(),
                    want.linf_recon_index,
                    want.linf_coef.to_bits()
                ),
                "case {case}, n = {n}"
            );
            assert!(got.sums_skipped && !want.sums_skipped);
        }
    }

    #[test]
    fn nan_is_never_hidden() {
        let e = StepErrors::of(1.0, 0, &[0.0, f64::NAN], &[0.5, 0.0], &[0.0, 0.0]);
        assert!(e.linf_recon.is_nan());
        let mut t = ErrorTracker::new();
        t.record(StepErrors::of(0.5, 0, &[0.0], &[0.9], &[0.0]));
        t.record(e);
        assert!(t.report(1.0, |_| vec![]).unwrap().linf_error.is_nan());
    }
}
