// `!(a <= b)` is deliberate: it is true for NaN as well as for a > b.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
//! Scans of `f64` slices that the compiler turns into vector code: zero tests, max|v| and
//! the first and last value above a threshold. Each returns exactly what the obvious
//! sequential loop returns (the tests hold them to it); they read the slice in lanes of
//! [`LANES`] values without an early exit inside a group, so a group compiles to a few
//! vector compares and one reduction rather than a branch per value.

/// Values per group: two 256-bit vectors, or one 512-bit.
pub const LANES: usize = 8;

/// The bits of `v` but the sign: zero exactly for ±0 (NaN and every other value non-zero).
#[inline(always)]
fn magnitude_bits(v: f64) -> u64 {
    v.to_bits() & !(1u64 << 63)
}

/// Whether every value is ±0 (`s.iter().all(|&v| v == 0.0)`).
#[inline]
pub fn all_zero(s: &[f64]) -> bool {
    let mut groups = s.chunks_exact(LANES);
    for g in &mut groups {
        if g.iter().fold(0u64, |acc, &v| acc | magnitude_bits(v)) != 0 {
            return false;
        }
    }
    groups.remainder().iter().all(|&v| magnitude_bits(v) == 0)
}

/// Set every value to +0 (`s.fill(0.0)`), writing only the pieces of 64 values that are not
/// already all +0. Where the slice already holds zeros (a right-hand side's vanishing blocks
/// from one evaluation to the next) this reads the memory instead of writing it: the cache
/// lines stay clean, with no write-back to memory.
#[inline]
pub fn fill_zero(s: &mut [f64]) {
    for piece in s.chunks_mut(64) {
        if piece.iter().fold(0u64, |acc, &v| acc | v.to_bits()) != 0 {
            piece.fill(0.0);
        }
    }
}

/// max_i |s_i| ignoring NaNs, starting from +0 (`s.iter().fold(0.0, |m, v| m.max(v.abs()))`).
/// The maximum of a set does not depend on the order it is taken in, so lanes give the
/// same value.
#[inline]
pub fn max_abs(s: &[f64]) -> f64 {
    // The finiteness flag is dead here and compiled away.
    max_abs_lanes(s).0
}

/// max_i |s_i| if every value is finite, None otherwise (an infinity or a NaN). The
/// maximum is order-free, so lanes give the sequential loop's value. Always inlined, so it
/// runs in the instruction set of its caller ([`max_abs_at`]'s AVX-512 copy).
#[inline(always)]
pub fn max_abs_finite(s: &[f64]) -> Option<f64> {
    let (best, bad) = max_abs_lanes(s);
    (!bad).then_some(best)
}

/// [`max_abs`], and whether some value is not finite.
#[inline(always)]
fn max_abs_lanes(s: &[f64]) -> (f64, bool) {
    let mut m = [0.0f64; LANES];
    // Stays false while every |v| ≤ f64::MAX (false for ±inf, and for NaN as well).
    let mut bad = [false; LANES];
    let mut groups = s.chunks_exact(LANES);
    for g in &mut groups {
        for ((ml, bl), v) in m.iter_mut().zip(bad.iter_mut()).zip(g) {
            let a = v.abs();
            // False for a NaN: it is skipped, as f64::max skips it.
            *ml = if a > *ml { a } else { *ml };
            *bl |= !(a <= f64::MAX);
        }
    }
    let mut best = m.into_iter().fold(0.0f64, |acc, v| if v > acc { v } else { acc });
    let mut any_bad = bad.iter().any(|&b| b);
    for v in groups.remainder() {
        let a = v.abs();
        best = if a > best { a } else { best };
        any_bad |= !(a <= f64::MAX);
    }
    (best, any_bad)
}

/// Whether some value of the group has |v| > `tiny` (false for NaN, as the comparison is).
#[inline(always)]
fn any_above(g: &[f64], tiny: f64) -> bool {
    g.iter().fold(false, |acc, v| acc | (v.abs() > tiny))
}

/// The index of the first value with |v| > `tiny` (`s.iter().position(|v| v.abs() > tiny)`).
#[inline]
pub fn first_above(s: &[f64], tiny: f64) -> Option<usize> {
    first_where(s, |v| v.abs() > tiny)
}

/// `s.iter().position(|&v| hit(v))`, a group of [`LANES`] values at a time: each group is
/// tested whole without an early exit (so it vectorises), and only the group that holds
/// the first hit is searched value by value.
#[inline(always)]
fn first_where(s: &[f64], hit: impl Fn(f64) -> bool) -> Option<usize> {
    let mut groups = s.chunks_exact(LANES);
    for (k, g) in (&mut groups).enumerate() {
        if g.iter().fold(false, |acc, &v| acc | hit(v)) {
            return g.iter().position(|&v| hit(v)).map(|i| k * LANES + i);
        }
    }
    let at = s.len() - groups.remainder().len();
    groups.remainder().iter().position(|&v| hit(v)).map(|i| at + i)
}

/// The index of the last value with |v| > `tiny` (`s.iter().rposition(|v| v.abs() > tiny)`).
#[inline]
pub fn last_above(s: &[f64], tiny: f64) -> Option<usize> {
    let groups = s.rchunks_exact(LANES);
    let head = groups.remainder();
    for (k, g) in groups.enumerate() {
        if any_above(g, tiny) {
            let start = s.len() - (k + 1) * LANES;
            return g.iter().rposition(|v| v.abs() > tiny).map(|i| start + i);
        }
    }
    head.iter().rposition(|v| v.abs() > tiny)
}

/// The largest finite |v| of a state, the index of its first occurrence, and the index of
/// the first non-finite value: what one pass `for (i, v)`, moving on strictly larger finite
/// values, finds (from (+0, index 0, none)). The time loop's blow-up check.
pub type MaxAbs = (f64, usize, Option<usize>);

/// [`MaxAbs`] of a piece of a state whose first value has index `offset` (an all-zero piece
/// gives (+0, offset, None)). Pieces combine in their order with [`merge_max_abs`].
///
/// Compiled for AVX-512 where the CPU has it (the same comparisons, so the same result).
pub fn max_abs_at(s: &[f64], offset: usize) -> MaxAbs {
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn wide(s: &[f64], offset: usize) -> MaxAbs {
        max_abs_at_portable(s, offset)
    }
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512 F (checked).
        return unsafe { wide(s, offset) };
    }
    max_abs_at_portable(s, offset)
}

/// [`max_abs_at`] for whatever the caller is compiled for.
#[inline(always)]
fn max_abs_at_portable(s: &[f64], offset: usize) -> MaxAbs {
    // All finite (the rule): the maximum from vector lanes, then its first index, which is
    // where the loop below, moving on strictly larger values, stops.
    if let Some(m) = max_abs_finite(s) {
        let at = if m > 0.0 {
            first_where(s, |v| v.abs() == m).expect("the maximum is attained")
        } else {
            0
        };
        return (m, offset + at, None);
    }
    let mut best = (0.0f64, offset, None);
    for (k, v) in s.iter().enumerate() {
        if !v.is_finite() {
            if best.2.is_none() {
                best.2 = Some(offset + k);
            }
        } else if v.abs() > best.0 {
            best.0 = v.abs();
            best.1 = offset + k;
        }
    }
    best
}

/// The [`MaxAbs`] of two consecutive pieces, `a` before `b`: the larger maximum, `a`'s on a
/// tie (its index comes first), and the first non-finite index of either.
#[inline]
pub fn merge_max_abs(a: MaxAbs, b: MaxAbs) -> MaxAbs {
    let nf = match (a.2, b.2) {
        (Some(i), Some(j)) => Some(i.min(j)),
        (x, y) => x.or(y),
    };
    if b.0 > a.0 {
        (b.0, b.1, nf)
    } else {
        (a.0, a.1, nf)
    }
}

/// A xorshift generator of u64s from `seed` (non-zero), for the crate's randomised tests.
#[cfg(test)]
pub(crate) fn xorshift(mut seed: u64) -> impl FnMut() -> u64 {
    move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Slices of every length up to 40 of values drawn from ±0, NaN, ±inf, tiny and
    /// ordinary numbers (mostly zeros, so that the zero tests see both answers): each scan
    /// against its sequential definition.
    #[test]
    fn scans_are_their_sequential_loops() {
        let mut next = xorshift(0x2545_f491_4f6c_dd1d);
        let values = [
            0.0,
            -0.0,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e-300,
            -3.5,
            2.0,
            1e-19,
            7.25,
        ];
        for case in 0..20_000 {
            let n = (case % 41) as usize;
            let s: Vec<f64> = (0..n)
                .map(|_| match next() % 16 {
                    0 => values[(next() % values.len() as u64) as usize],
                    1 => ((next() % 2001) as f64 - 1000.0) / 128.0,
                    _ => [0.0, -0.0][(next() % 2) as usize],
                })
                .collect();
            let tiny = [0.0, 1e-20, 1.0, 3.0][(next() % 4) as usize];
            assert_eq!(all_zero(&s), s.iter().all(|&v| v == 0.0), "{s:?}");
            let finite = s.iter().all(|v| v.is_finite());
            let got = max_abs_finite(&s).map(f64::to_bits);
            assert_eq!(
                got,
                finite.then(|| s.iter().fold(0.0f64, |m, v| m.max(v.abs())).to_bits()),
                "{s:?}"
            );
            let want = s.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert_eq!(max_abs(&s).to_bits(), want.to_bits(), "{s:?}");
            assert_eq!(
                first_above(&s, tiny),
                s.iter().position(|v| v.abs() > tiny),
                "{s:?} {tiny}"
            );
            assert_eq!(
                last_above(&s, tiny),
                s.iter().rposition(|v| v.abs() > tiny),
                "{s:?} {tiny}"
            );
        }
    }

    /// `fill_zero` leaves +0 everywhere, as `fill(0.0)` does, whatever was there: slices
    /// of up to 300 values, +0 but for a few entries (a −0, a NaN, a number) placed in
    /// some of the pieces of 64.
    #[test]
    fn fill_zero_is_fill_with_plus_zero() {
        let mut next = xorshift(0x9e37_79b9_7f4a_7c15);
        for case in 0..5_000 {
            let n = (case % 301) as usize;
            let mut s = vec![0.0; n];
            for _ in 0..next() % 4 {
                if n > 0 {
                    let at = (next() % n as u64) as usize;
                    s[at] = [-0.0, f64::NAN, 1.5, -1e-300][(next() % 4) as usize];
                }
            }
            fill_zero(&mut s);
            assert!(s.iter().all(|v| v.to_bits() == 0), "case {case}: {s:?}");
        }
    }
}
