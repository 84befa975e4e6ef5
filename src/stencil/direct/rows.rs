//! The 2-D loop by input rows, with pairs of output rows sharing their loads.
//!
//! A 2-D stencil of a radial kernel is exactly symmetric in the column offset for the value
//! and the row derivative, and antisymmetric for the column derivative (the weights of
//! (q, −k) and (q, k) are computed from the same squares). So input row q reaches an output
//! through the column sums s = ρ(q, c − k) + ρ(q, c + k) and differences d = ρ(q, c − k) −
//! ρ(q, c + k), k = 0 … K(q): [ρ] += w·s, ∂₀[ρ] += g₀·s, ∂₁[ρ] += g₁·d (at k = 0 only the
//! value and ∂₀ take the point itself).
//!
//! Two neighbouring output rows read the same input rows, so one load of each input vector,
//! one sum and one difference serve both: half the loads per multiply-add of the (k, −k)
//! pair loop, which on a host whose unaligned 512-bit loads split over cache lines is what
//! bounds that loop. Every output's operations are the same whether its row is paired or
//! not, and whichever other components are computed: input rows ascending, column
//! distances ascending within each, from a zero accumulator. So results do not depend on
//! the pairing, the block lengths, the work items or the request; they differ from the pair
//! loop's by rounding only (another summation order).

/// The weights of a 2-D stencil by input row, for [`block`].
#[derive(Debug)]
pub(super) struct RowTerms {
    /// Half-width m: input rows q = −m … m relative to the output row.
    pub(super) m: usize,
    /// Per q + m: the first term index and the number of terms (K(q) + 1).
    pub(super) rows: Vec<(usize, usize)>,
    /// Per term: the value weight, the row-derivative weight and the column-derivative
    /// weight of the point (q, −k); the column one is unused at k = 0.
    pub(super) wv: Vec<f64>,
    pub(super) g0: Vec<f64>,
    pub(super) g1: Vec<f64>,
}

impl RowTerms {
    /// The terms of a 2-D stencil given as (k, −k) pairs: offsets (row, column) of the
    /// positive half, their value weights and their gradient weights `g` (two per pair, the
    /// pair's contribution being g·(ρ(−k) − ρ(+k))), and the centre's value weight. `None`
    /// when the weights lack the symmetry the loop needs (then the pair loop is used).
    pub(super) fn new(m: usize, offsets: &[[i64; 2]], w: &[f64], g: &[f64], center: f64) -> Option<RowTerms> {
        let side = 2 * m + 1;
        let at = |q: i64, c: i64| ((q + m as i64) as usize) * side + (c + m as i64) as usize;
        // Every point's weights: value, ∂₀, ∂₁ (None: not in the stencil).
        let mut pt: Vec<Option<[f64; 3]>> = vec![None; side * side];
        pt[at(0, 0)] = Some([center, 0.0, 0.0]);
        for (p, &[q, c]) in offsets.iter().enumerate() {
            if q.unsigned_abs() as usize > m || c.unsigned_abs() as usize > m {
                return None;
            }
            let (gq, gc) = (g[2 * p], g[2 * p + 1]);
            // The point −k enters with +g, the point +k with −g.
            pt[at(-q, -c)] = Some([w[p], gq, gc]);
            pt[at(q, c)] = Some([w[p], -gq, -gc]);
        }
        let mut terms = RowTerms {
            m,
            rows: Vec::with_capacity(side),
            wv: Vec::new(),
            g0: Vec::new(),
            g1: Vec::new(),
        };
        for q in -(m as i64)..=m as i64 {
            let first = terms.wv.len();
            let mut k = 0i64;
            while k <= m as i64 {
                let (Some(lo), Some(hi)) = (pt[at(q, -k)], pt[at(q, k)]) else {
                    break;
                };
                // Exact symmetry: the same value and ∂₀ weights on both sides, opposite ∂₁
                // weights (zero at k = 0).
                let same = lo[0] == hi[0] && lo[1] == hi[1] && lo[2] == -hi[2];
                if !same || (k == 0 && lo[2] != 0.0) {
                    return None;
                }
                terms.wv.push(lo[0]);
                terms.g0.push(lo[1]);
                terms.g1.push(lo[2]);
                k += 1;
            }
            // The row's points must be the contiguous run −K … K, and the centre row's must
            // include the centre.
            if (k..=m as i64).any(|c| pt[at(q, c)].is_some() || pt[at(q, -c)].is_some()) || k == 0 {
                return None;
            }
            terms.rows.push((first, terms.wv.len() - first));
        }
        Some(terms)
    }

    /// Number of terms (about half the stencil's points).
    #[cfg(test)]
    pub(super) fn len(&self) -> usize {
        self.wv.len()
    }
}

use super::madd;

/// Accumulate a block of `B` consecutive outputs in each of `R` consecutive output rows, the
/// first at padded index `base` and row `r` at `base + r·stride`: `acc[r][0]` the value (when
/// `V`), `acc[r][1]` ∂₀ (when `G0`), `acc[r][2]` ∂₁ (when `G1`).
///
/// # Safety
/// Every input read must lie in `p`: `base ≥ m·stride + m` and `base + (R − 1 + m)·stride +
/// m + B ≤ p.len()`.
#[inline(always)]
// The lane index l runs over raw input pointers and several accumulator arrays at once.
#[allow(clippy::needless_range_loop)]
pub(super) unsafe fn block<
    const V: bool,
    const G0: bool,
    const G1: bool,
    const R: usize,
    const B: usize,
    const FMA: bool,
>(
    p: &[f64],
    base: usize,
    stride: usize,
    t: &RowTerms,
    out: &mut [[[f64; B]; 3]; R],
) {
    // The sums in an array of this function's own, stored to `out` at the end: `out` is the
    // caller's buffer, also read in slices of varying length, which LLVM cannot split into
    // registers; whether it then kept the sums in registers over the k loop anyway changed
    // with unrelated edits elsewhere in the crate (one build stored them to the stack on
    // every term, 2× slower). A local array is split into registers once the loops over
    // rows and lanes are unrolled.
    let mut acc = [[[0.0f64; B]; 3]; R];
    let m = t.m as isize;
    let pp = p.as_ptr();
    let (wv, g0, g1) = (&t.wv[..], &t.g0[..], &t.g1[..]);
    for q in -m..=m + R as isize - 1 {
        // SAFETY: rows base + (q ± …)·stride lie in p (the caller's promise).
        let row = unsafe { pp.offset(base as isize + q * stride as isize) };
        // Each output row's terms from this input row (none when it is out of reach).
        let mut first = [0usize; R];
        let mut count = [0usize; R];
        for r in 0..R {
            let dq = q - r as isize;
            if dq.abs() <= m {
                (first[r], count[r]) = t.rows[(dq + m) as usize];
            }
        }
        let both = count.iter().copied().min().unwrap_or(0);
        // k = 0: the point itself, for the value and ∂₀.
        if V || G0 {
            for r in 0..R {
                if count[r] == 0 {
                    continue;
                }
                let i = first[r];
                // SAFETY: terms are indexed inside their row's range.
                let (w, a0) = unsafe { (*wv.get_unchecked(i), *g0.get_unchecked(i)) };
                for l in 0..B {
                    // SAFETY: column l of this row lies in p.
                    let a = unsafe { *row.add(l) };
                    if V {
                        acc[r][0][l] = madd::<FMA>(w, a, acc[r][0][l]);
                    }
                    if G0 {
                        acc[r][1][l] = madd::<FMA>(a0, a, acc[r][1][l]);
                    }
                }
            }
        }
        // k = 1 … both − 1: one sum and one difference serve every row.
        for k in 1..both {
            // SAFETY: as above; |k| ≤ m.
            let (lo, hi) = unsafe { (row.sub(k), row.add(k)) };
            let mut w = [[0.0; 3]; R];
            for r in 0..R {
                let i = first[r] + k;
                // SAFETY: k < count[r].
                w[r] = unsafe { [*wv.get_unchecked(i), *g0.get_unchecked(i), *g1.get_unchecked(i)] };
            }
            for l in 0..B {
                // SAFETY: as above.
                let (a, b) = unsafe { (*lo.add(l), *hi.add(l)) };
                let (s, d) = (a + b, a - b);
                for r in 0..R {
                    add_term::<V, G0, G1, B, FMA>(&mut acc[r], l, w[r], s, d);
                }
            }
        }
        // The rows that reach further along this input row, one at a time.
        for r in 0..R {
            for k in both.max(1)..count[r] {
                // SAFETY: as above; k < count[r].
                let (lo, hi) = unsafe { (row.sub(k), row.add(k)) };
                let i = first[r] + k;
                let w = unsafe { [*wv.get_unchecked(i), *g0.get_unchecked(i), *g1.get_unchecked(i)] };
                for l in 0..B {
                    let (a, b) = unsafe { (*lo.add(l), *hi.add(l)) };
                    add_term::<V, G0, G1, B, FMA>(&mut acc[r], l, w, a + b, a - b);
                }
            }
        }
    }
    *out = acc;
}

/// [`block`] for one row of every component in a block of 12, for AVX2: the same
/// operations in the same order (the point itself for the value and ∂₀, then k = 1 … K(q),
/// input row by input row), so the same bits. At this length the generic loop's nine
/// accumulators spill (LLVM keeps more temporaries live than 16 ymm registers hold), and
/// at blocks of 8 its six multiply-add chains leave the units idle for their latency. Here
/// the k loop is written out: nine accumulators, a term's three weights, and one vector's
/// two inputs and sum, 15 registers, nine independent chains.
///
/// # Safety
/// The CPU has AVX2 and FMA; `base` as for [`block`] with R = 1 and B = 12; `acc` points to
/// 36 values (component-major, 12 outputs each).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn block_all_12_avx2(p: &[f64], base: usize, stride: usize, t: &RowTerms, acc: *mut f64) {
    use std::arch::asm;
    use std::arch::x86_64::*;
    let m = t.m as isize;
    let pp = p.as_ptr();
    let (wv, g0, g1) = (&t.wv[..], &t.g0[..], &t.g1[..]);
    let z = _mm256_setzero_pd();
    let [mut v0, mut v1, mut v2, mut a0, mut a1, mut a2, mut b0, mut b1, mut b2] = [z; 9];
    for q in -m..=m {
        let (first, count) = t.rows[(q + m) as usize];
        // SAFETY: the caller's promise (as for `block`); terms index inside their row's range.
        unsafe {
            let row = pp.offset(base as isize + q * stride as isize);
            // k = 0: the point itself, for the value and ∂₀.
            let w = _mm256_set1_pd(*wv.get_unchecked(first));
            let w0 = _mm256_set1_pd(*g0.get_unchecked(first));
            let x = [0, 4, 8].map(|j| _mm256_loadu_pd(row.add(j)));
            v0 = _mm256_fmadd_pd(w, x[0], v0);
            a0 = _mm256_fmadd_pd(w0, x[0], a0);
            v1 = _mm256_fmadd_pd(w, x[1], v1);
            a1 = _mm256_fmadd_pd(w0, x[1], a1);
            v2 = _mm256_fmadd_pd(w, x[2], v2);
            a2 = _mm256_fmadd_pd(w0, x[2], a2);
            if count < 2 {
                continue;
            }
            // k = 1 … count − 1: s = ρ(c − k) + ρ(c + k), d = ρ(c − k) − ρ(c + k); [ρ] += w·s,
            // ∂₀ += g₀·s, ∂₁ += g₁·d, for the three vectors of the block.
            asm!(
                "2:",
                "vbroadcastsd {w}, qword ptr [{pw} + 8*{i}]",
                "vbroadcastsd {x}, qword ptr [{p0} + 8*{i}]",
                "vbroadcastsd {y}, qword ptr [{p1} + 8*{i}]",
                "vmovupd {a}, ymmword ptr [{lo}]",
                "vmovupd {b}, ymmword ptr [{hi}]",
                "vaddpd {s}, {a}, {b}",
                "vsubpd {a}, {a}, {b}",
                "vfmadd231pd {v0}, {w}, {s}",
                "vfmadd231pd {a0}, {x}, {s}",
                "vfmadd231pd {b0}, {y}, {a}",
                "vmovupd {a}, ymmword ptr [{lo} + 32]",
                "vmovupd {b}, ymmword ptr [{hi} + 32]",
                "vaddpd {s}, {a}, {b}",
                "vsubpd {a}, {a}, {b}",
                "vfmadd231pd {v1}, {w}, {s}",
                "vfmadd231pd {a1}, {x}, {s}",
                "vfmadd231pd {b1}, {y}, {a}",
                "vmovupd {a}, ymmword ptr [{lo} + 64]",
                "vmovupd {b}, ymmword ptr [{hi} + 64]",
                "vaddpd {s}, {a}, {b}",
                "vsubpd {a}, {a}, {b}",
                "vfmadd231pd {v2}, {w}, {s}",
                "vfmadd231pd {a2}, {x}, {s}",
                "vfmadd231pd {b2}, {y}, {a}",
                "sub {lo}, 8",
                "add {hi}, 8",
                "inc {i}",
                "cmp {i}, {end}",
                "jb 2b",
                pw = in(reg) wv.as_ptr(),
                p0 = in(reg) g0.as_ptr(),
                p1 = in(reg) g1.as_ptr(),
                i = inout(reg) first + 1 => _,
                end = in(reg) first + count,
                lo = inout(reg) row.sub(1) => _,
                hi = inout(reg) row.add(1) => _,
                w = out(ymm_reg) _,
                x = out(ymm_reg) _,
                y = out(ymm_reg) _,
                a = out(ymm_reg) _,
                b = out(ymm_reg) _,
                s = out(ymm_reg) _,
                v0 = inout(ymm_reg) v0,
                v1 = inout(ymm_reg) v1,
                v2 = inout(ymm_reg) v2,
                a0 = inout(ymm_reg) a0,
                a1 = inout(ymm_reg) a1,
                a2 = inout(ymm_reg) a2,
                b0 = inout(ymm_reg) b0,
                b1 = inout(ymm_reg) b1,
                b2 = inout(ymm_reg) b2,
                options(nostack, readonly),
            );
        }
    }
    // SAFETY: `acc` holds 36 values.
    unsafe {
        for (j, [v, a, b]) in [[v0, a0, b0], [v1, a1, b1], [v2, a2, b2]].into_iter().enumerate() {
            _mm256_storeu_pd(acc.add(4 * j), v);
            _mm256_storeu_pd(acc.add(12 + 4 * j), a);
            _mm256_storeu_pd(acc.add(24 + 4 * j), b);
        }
    }
}

/// One term into lane `l` of one row's accumulators: [ρ] += w₀·s, ∂₀ += w₁·s, ∂₁ += w₂·d (the
/// components the request computes).
#[inline(always)]
fn add_term<const V: bool, const G0: bool, const G1: bool, const B: usize, const FMA: bool>(
    acc: &mut [[f64; B]; 3],
    l: usize,
    w: [f64; 3],
    s: f64,
    d: f64,
) {
    if V {
        acc[0][l] = madd::<FMA>(w[0], s, acc[0][l]);
    }
    if G0 {
        acc[1][l] = madd::<FMA>(w[1], s, acc[1][l]);
    }
    if G1 {
        acc[2][l] = madd::<FMA>(w[2], d, acc[2][l]);
    }
}

/// Where one call of [`segment`] writes: the values (when asked for and `write_v`) and the
/// gradient buffer (axis-major, `n` points per axis), the first output index of the first
/// row and the output stride between rows (the line length).
#[derive(Clone, Copy)]
pub(super) struct Outputs {
    pub(super) vals: super::OutPtr,
    pub(super) grads: super::OutPtr,
    pub(super) write_v: bool,
    pub(super) n: usize,
    pub(super) out0: usize,
    pub(super) line: usize,
}

/// Process `len` outputs of `R` consecutive rows, the first row's first output at padded
/// index `base`: blocks of `B`, then blocks of 8 for the rest, the last of them computed
/// whole and stored in part (its other lanes read inputs past the outputs' windows and are
/// dropped; each stored output's operations are the same). Without `over` (a padded array
/// with no room for that), single outputs instead of the partial block. With `X` (only in
/// code compiled for AVX2 and FMA), blocks of 12 single rows of every component take
/// [`block_all_12_avx2`].
///
/// # Safety
/// With `X`, the CPU has AVX2 and FMA. `base − m·stride − m ≥ 0` and `base + (R − 1 +
/// m)·stride + m + len ≤ p.len()`, plus 7 with `over`; the outputs `out0 + r·line + [0, len)` of every row r and written component
/// lie in their buffers and are written by this call only.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn segment<
    const V: bool,
    const G0: bool,
    const G1: bool,
    const R: usize,
    const B: usize,
    const FMA: bool,
    const X: bool,
>(
    p: &[f64],
    stride: usize,
    t: &RowTerms,
    base: usize,
    len: usize,
    over: bool,
    o: Outputs,
) {
    let mut bb = [[[0.0; B]; 3]; R];
    let mut b8 = [[[0.0; 8]; 3]; R];
    let mut b1 = [[[0.0; 1]; 3]; R];
    let mut j = 0;
    while j < len {
        let width = if j + B <= len {
            B
        } else if B > 8 && (j + 8 <= len || over) {
            8
        } else {
            1
        };
        // Outputs stored: all of the block but at the end of a partial one.
        let keep = width.min(len - j);
        // SAFETY: the caller's promise covers outputs j .. j + width of every row.
        let out: [[&[f64]; 3]; R] = unsafe {
            match width {
                1 => {
                    block::<V, G0, G1, R, 1, FMA>(p, base + j, stride, t, &mut b1);
                    std::array::from_fn(|r| std::array::from_fn(|c| &b1[r][c][..]))
                }
                8 if B > 8 => {
                    block::<V, G0, G1, R, 8, FMA>(p, base + j, stride, t, &mut b8);
                    std::array::from_fn(|r| std::array::from_fn(|c| &b8[r][c][..]))
                }
                // Blocks of 12 with every component on AVX2 (`X`): the written-out loop.
                #[cfg(target_arch = "x86_64")]
                _ if X && V && G0 && G1 && R == 1 && B == 12 && FMA => {
                    block_all_12_avx2(p, base + j, stride, t, bb.as_mut_ptr().cast());
                    std::array::from_fn(|r| std::array::from_fn(|c| &bb[r][c][..]))
                }
                _ => {
                    block::<V, G0, G1, R, B, FMA>(p, base + j, stride, t, &mut bb);
                    std::array::from_fn(|r| std::array::from_fn(|c| &bb[r][c][..]))
                }
            }
        };
        for (r, out) in out.iter().enumerate() {
            let out = out.map(|c| &c[..keep]);
            let at = o.out0 + r * o.line + j;
            // SAFETY: the caller's promise.
            unsafe {
                if V && o.write_v {
                    std::slice::from_raw_parts_mut(o.vals.get().add(at), keep).copy_from_slice(out[0]);
                }
                if G0 {
                    std::slice::from_raw_parts_mut(o.grads.get().add(at), keep).copy_from_slice(out[1]);
                }
                if G1 {
                    std::slice::from_raw_parts_mut(o.grads.get().add(o.n + at), keep).copy_from_slice(out[2]);
                }
            }
        }
        j += keep;
    }
}

#[cfg(test)]
mod tests {
    use super::RowTerms;
    use crate::grid::Grid;
    use crate::kernel::Kernel;
    use crate::stencil::{DirectEngine, Stencil};

    #[test]
    fn radial_2d_stencils_take_the_row_loop_with_half_their_points_as_terms() {
        for (smooth, order) in [(2, 4), (3, 6)] {
            let kernel = Kernel::wendland(2, smooth, order).unwrap();
            for (h, eps) in [(2f64.powi(-6), 0.1), (2f64.powi(-7), 0.2), (0.1, 0.55)] {
                let grid = Grid::new(&[-1.0, -1.0], &[1.0, 1.0], h).unwrap();
                let st = Stencil::new(&kernel, h, eps);
                let e = DirectEngine::new(&grid, &st);
                let t = e.rows2.as_ref().expect("a radial 2-D stencil takes the row loop");
                // Each input row's terms cover its 2K + 1 points: Σ(K + 1) = (2P + 1 + 2m + 1)/2.
                let m = st.half_width();
                assert_eq!(t.len(), st.pairs() + m + 1, "h {h}, eps {eps}");
                assert_eq!(t.rows.len(), 2 * m + 1);
            }
            // Narrow stencils keep the pair loop.
            let (h, eps) = (0.1, 0.45);
            let grid = Grid::new(&[-1.0, -1.0], &[1.0, 1.0], h).unwrap();
            let st = Stencil::new(&kernel, h, eps);
            assert_eq!(st.half_width(), 4);
            assert!(DirectEngine::new(&grid, &st).rows2.is_none());
        }
    }

    #[test]
    fn weights_without_the_symmetry_fall_back_to_the_pair_loop() {
        let kernel = Kernel::wendland(2, 2, 4).unwrap();
        let h = 2f64.powi(-6);
        let st = Stencil::new(&kernel, h, 0.05);
        let offsets: Vec<[i64; 2]> = (0..st.pairs()).map(|p| [st.offset(p)[0], st.offset(p)[1]]).collect();
        let w: Vec<f64> = (0..st.pairs()).map(|p| st.value_weight(p)).collect();
        let g: Vec<f64> = (0..st.pairs()).flat_map(|p| st.grad_weight(p).to_vec()).collect();
        let m = st.half_width();
        assert!(RowTerms::new(m, &offsets, &w, &g, st.center()).is_some());
        // One pair with a column offset: break the value's mirror symmetry, then the column
        // derivative's antisymmetry.
        let p = offsets.iter().position(|o| o[0] == 1 && o[1] == 2).unwrap();
        let mut w2 = w.clone();
        w2[p] *= 1.0 + f64::EPSILON;
        assert!(RowTerms::new(m, &offsets, &w2, &g, st.center()).is_none());
        let mut g2 = g.clone();
        g2[2 * p + 1] *= 1.0 + f64::EPSILON;
        assert!(RowTerms::new(m, &offsets, &w, &g2, st.center()).is_none());
        // A column-derivative weight on the column of the output itself.
        let p0 = offsets.iter().position(|o| o[0] == 1 && o[1] == 0).unwrap();
        let mut g3 = g.clone();
        g3[2 * p0 + 1] = 1e-3;
        assert!(RowTerms::new(m, &offsets, &w, &g3, st.center()).is_none());
    }
}
