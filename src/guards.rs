//! Validity guards: a run says when its answer stops meaning what the method promises.
//!
//! Two assumptions of the scheme can fail silently during a run; the first has a guard, the
//! second two:
//!
//! - **Edge** (zero axes only). The convolution takes the state as zero beyond the ends of a
//!   zero axis: the method lives on Rⁿ and the box is expected to hold the whole support. The
//!   guard watches the band of points within ε of every zero edge — exactly the points whose
//!   stencil reads values taken as zero — and fires when |ρ_i| or |\[ρ\]_i| there exceeds
//!   max([`EDGE_THRESHOLD`], [`EDGE_OVER_S0`] · S₀) × max|ρ| (S₀ below: the scheme's own
//!   error level, so that the dispersive tails of a coarse run do not count as the solution). The scheme's own tails sit far below that: the support of the
//!   coefficients spreads by ε with every right-hand side, but the values carried that way fall
//!   off faster than exponentially (below 1e-12 of max|ρ| a few ε out on every file in
//!   `problems/`), while a solution leaving the box puts values of its own size there.
//! - **Smoothness.** The error theorem assumes a smooth solution; past a shock (Burgers) or a
//!   kink the output is meaningless. The indicator is the part of the coefficients that the
//!   kernel's low-pass convolution removes, in the spirit of Persson and Peraire's modal sensor:
//!   S = max_i |ρ_i − \[ρ\]_i| / max_i |ρ_i|. For a smooth, resolved solution S is of the size
//!   of the scheme's own error (it is at most the coefficient error plus the reconstruction
//!   error) and stays near its initial value S₀; when a shock forms, the coefficients grow a
//!   grid-scale part that the convolution filters out, and S climbs by orders of magnitude
//!   within a fraction of the breaking time. The guard fires when
//!   S > max([`SMOOTHNESS_FLOOR`], [`SMOOTHNESS_GROWTH`] × S₀): growth, so that a coarse but
//!   smooth run (whose S is large from the start, e.g. 0.1 on the rotation file's defaults)
//!   is not mistaken for a shock, and a floor, so that a growth from rounding level is not
//!   either.
//!
//! - **Kink** (on ∇\[ρ\]). The smoothness indicator sees a kink of a Hamilton–Jacobi solution
//!   only as ε·|jump of ∇ρ|, late or never (Osher and Shu's test at h = 2⁻¹¹, ε = 2⁻⁶: not
//!   by 3 t*). The kink indicator watches what comes before the jump instead: for
//!   ∂t ρ + H(∇ρ) = 0 the gradient p is constant along a characteristic and the Hessian A obeys
//!   the Riccati equation dA/dt = −A H''(p) A, so A(t) = A₀ (I + t H''(p) A₀)⁻¹ grows as
//!   1/(1 − t/t*) on the characteristic that kinks first and is infinite at the kink time t*.
//!   The indicator is the largest Frobenius norm of the reconstruction's Hessian (central
//!   differences of ∇\[ρ\], which every step computes), and it fires when that has grown
//!   [`KINK_GROWTH`]-fold since t = 0 (0.9 t* for H'' constant along the path): before the
//!   jump, without a threshold in units of the data, for any kernel. Past the kink the
//!   reconstruction smooths the jump over ε and the growth stays 50–100-fold, so a run that
//!   starts past a kink is not mistaken for a smooth one either. The indicator runs only
//!   where that Riccati term exists: when f's derivatives are known and ∂f/∂(∇ρ) reads ∇ρ.
//!   An f affine in ∇ρ (transport; Burgers as ρ ρ_x) creates no kink through the gradient:
//!   its steepening is a shock of ρ, the smoothness guard's (and ρ_xx grows there as
//!   (1 − t/t*)⁻³, tenfold by 0.54 t*, which would make a growth test fire on smooth Burgers
//!   runs such as the paper's benchmark at h = 2⁻¹¹, ε = 2⁻⁸). On the files in `problems/`
//!   with an f curved in ∇ρ the growth stays at 1.5 and below, and constant-coefficient and
//!   rotating transport would keep the Hessian's norm in any case.
//!
//! A fourth check runs once, before the first step: the **initial** check fires when S₀
//! itself, the reconstruction error of the initial data, exceeds [`INITIAL_LIMIT`] (a kernel
//! finer than the grid, data that does not vanish at a zero edge, ε too large for the
//! data). It follows the smoothness guard's setting, as the kink indicator does.
//!
//! Both are checked every [`Guards::every`] steps (more often in a short run: at least
//! [`MIN_CHECKS`] times) and at t_end, on quantities the time loop
//! already has (the state and its reconstruction), with reductions over the owned points
//! of every process. Each guard fires at most once per run.

use crate::grid::{Boundary, Grid, MAX_DIM};
use serde::{Deserialize, Serialize};

/// Band values above this fraction of max|ρ| fire the edge guard (or above
/// [`EDGE_OVER_S0`] · S₀ if that is larger). Measured (2026-12-15): the largest band value on
/// the files in `problems/` at their defaults is 1.3e-3 of max|ρ| (transport_rotation_2d,
/// whose coarse defaults leave dispersive tails of that size across the box, S₀ = 2.0e-3);
/// the drift template's bump leaving its box gives 1.1e-2 at the first check after its
/// support meets the band and 0.75 at the next one.
pub const EDGE_THRESHOLD: f64 = 5e-3;
/// The edge threshold is at least this multiple of S₀, the scheme's own error level at
/// t = 0: an under-resolved run spreads dispersive tails over the whole box at a few times
/// that level, which is the scheme's error, not the solution leaving. Measured: three turns
/// of a coarse rotation (tests/stability_stress.rs, h = 2⁻⁵, ε = 2⁻², S₀ = 1.7e-2) put
/// 0.106 = 6.2 S₀ into the band of a box of radius 1.5.
pub const EDGE_OVER_S0: f64 = 10.0;
/// The smoothness indicator never fires below this (relative to max|ρ|). Measured
/// (2026-12-15): on the files in `problems/` at their defaults S stays below 1.4e-2
/// (transport_3d, coarse: S₀ = 1.3e-2) and grows at most 3.7-fold where it starts above 1e-4
/// (eikonal_2d); it grows more (36×, 300×) only from 1e-7 and 1e-8, to 4e-6. A Burgers bump
/// (1 − 4x²)₊³ has S ≈ 1e-6 until 0.6 t*, 5e-4 at 0.83 t* and 3e-2 at t* (h = 2⁻¹⁰,
/// ε = 2⁻⁶; at h = 2⁻¹², ε = 2⁻⁷ 1.2e-3 at 0.92 t* and 2.9e-2 at t*).
pub const SMOOTHNESS_FLOOR: f64 = 1e-2;
/// … nor below this factor times its value at t = 0.
pub const SMOOTHNESS_GROWTH: f64 = 20.0;
/// Steps between checks.
pub const DEFAULT_EVERY: u64 = 10;
/// Checks in a run at least: a run expected to take fewer than 50 · [`DEFAULT_EVERY`] steps
/// is checked every ⌊steps/50⌋ steps, every step below 100 (issue 44: a 2-D bump carried out
/// through an edge in 21 steps was first checked at t = 0.476, when the band already held
/// 0.645 of max|ρ|; it entered the band at t ≈ 0.18).
pub const MIN_CHECKS: u64 = 50;
/// Checks of the kink indicator in a run at least (at a multiple of the other guards' cadence,
/// and at least every [`DEFAULT_EVERY`] steps, so this only matters for runs of fewer than
/// 120 steps). It reads the Hessian of ∇\[ρ\], about 0.4 ms a check on
/// hamilton_jacobi_2d.kpde's 385² points: with 25 checks a run (every other of its 62 steps)
/// the guards took 2.3–2.6 % of the run, with 12 (every fifth) 1.3–1.6 % (BENCHMARKS.md,
/// issue 44). The kink it looks for forms through a growth the indicator sees from about
/// 0.9 t* on Osher and Shu's problem; 12 checks a run put the warning within t_end/12 of
/// that, inside [0.7, 1.5] t* for short runs to 7 t*.
pub const KINK_MIN_CHECKS: u64 = 12;

/// What a guard does when it fires.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GuardAction {
    /// Print a warning, record it, carry on (the default).
    #[default]
    Warn,
    /// Stop the run as failed (exit 3), keeping the last state.
    Stop,
    /// Do not check.
    Off,
}

impl GuardAction {
    /// Parse `warn`, `stop` or `off`.
    pub fn by_name(s: &str) -> Option<GuardAction> {
        match s {
            "warn" => Some(GuardAction::Warn),
            "stop" => Some(GuardAction::Stop),
            "off" => Some(GuardAction::Off),
            _ => None,
        }
    }
}

/// Which guard fired.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GuardKind {
    /// The solution reached a zero edge of the box.
    Edge,
    /// The solution stopped being smooth or resolved.
    Smoothness,
    /// The kernel does not reconstruct the initial data (checked once, at t = 0).
    Initial,
    /// The gradient is steepening towards a kink (a jump of ∇ρ) or a shock.
    Kink,
}

impl GuardKind {
    /// The name in summaries and `[checks]`.
    pub fn name(self) -> &'static str {
        match self {
            GuardKind::Edge => "edge",
            GuardKind::Smoothness => "smoothness",
            GuardKind::Initial => "initial",
            GuardKind::Kink => "kink",
        }
    }
}

/// The initial check fires when the reconstruction of the initial data misses it by more
/// than this fraction of max|ρ₀|: S₀ = max_i |ρ₀(x_i) − \[ρ₀\]_i| / max|ρ₀| > 5e-2. Nothing
/// but the data, the grid and the kernel enter, so it needs no exact solution. Measured
/// (2026-12-24): the files in `problems/` at their defaults have S₀ ≤ 1.3e-2 (transport_3d and
/// the 3-D `kpde new` template, the coarsest; every other file and template 2e-3 and below);
/// the three cases issue 44 found silent have 0.14 (the bump 0.5 + exp(−40x²) on a zero box,
/// h = 2⁻⁸, ε = 2⁻⁴), 0.42 (2 + cos 2πx on a zero box, same grid) and 0.64 (the order-8 kernel
/// at eps/h = 4 on eikonal_2d and lyapunov_pendulum_2d): the limit sits 4× above the first
/// group and 2.8× below the second.
pub const INITIAL_LIMIT: f64 = 5e-2;

/// The initial check's message: how badly, where, and the likely causes in the order of
/// what `near_edge` (the point's zero edge, if it lies within the stencil's reach of one) and
/// `finest` (the kernel's smallest scale's support in grid spacings) say.
pub fn initial_message(x: &[f64], s0: f64, near_edge: Option<&str>, finest: f64) -> String {
    let cause = match near_edge {
        Some(edge) => format!(
            "the initial data does not vanish at {edge}: beyond a zero edge the state is taken as zero, so the \
             kernel averages the data with zeros there; make the box larger, or the axis periodic if the \
             problem is"
        ),
        // The order-4 kernel's inner scale at eps/h = 4 spans 3.2 h, and S₀ = 1.5e-3 on
        // transport_periodic_1d there; the order-8 one's spans 1.6 h, and S₀ = 0.64.
        None if finest < 3.0 => format!(
            "the kernel's smallest scale spans only {finest:.2} grid spacings, too few to sample it: a larger \
             eps/h, a lower kernel order, or a reproducing kernel ([kernel] reproduce)"
        ),
        None => "eps is too large for the data's finest features, or h too coarse to resolve them: a smaller \
                 eps or h"
            .to_string(),
    };
    format!(
        "at t = 0 the kernel reconstructs the initial data with a relative error of {s0:.2e} at x = {x:?} \
         (max|ρ₀ − [ρ₀]|/max|ρ₀|, limit {INITIAL_LIMIT:.0e}): {cause}. The run's results are not to be trusted"
    )
}

/// A guard that fired: where, when and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GuardWarning {
    /// Which guard.
    pub kind: GuardKind,
    /// Time of the check that fired.
    pub t: f64,
    /// The worst point.
    pub x: Vec<f64>,
    /// What it means, in words.
    pub message: String,
}

impl std::fmt::Display for GuardWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

/// The guards of a solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Guards {
    /// The edge guard.
    pub edge: GuardAction,
    /// The smoothness guard.
    pub smoothness: GuardAction,
    /// Steps between checks (t_end is always checked).
    pub every: u64,
}

impl Default for Guards {
    fn default() -> Self {
        Guards {
            edge: GuardAction::Warn,
            smoothness: GuardAction::Warn,
            every: DEFAULT_EVERY,
        }
    }
}

impl Guards {
    /// Both guards set to stop (`--strict`).
    pub fn strict(self) -> Guards {
        let stop = |a: GuardAction| if a == GuardAction::Off { a } else { GuardAction::Stop };
        Guards {
            edge: stop(self.edge),
            smoothness: stop(self.smoothness),
            ..self
        }
    }
}

/// Which local points lie within ε of a zero edge of the global grid: on a zero axis d,
/// global index < m + 1 or ≥ N_d − m − 1 (m·h < ε). `local` is the global grid or a block of
/// it (same spacing, its own first index). None if no axis is a zero axis.
pub fn edge_band(global: &Grid, local: &Grid, half_width: usize) -> Option<Vec<bool>> {
    let dim = global.dim();
    let w = half_width + 1;
    let zero: Vec<usize> = (0..dim).filter(|&d| global.boundary()[d] == Boundary::Zero).collect();
    if zero.is_empty() {
        return None;
    }
    let shift: Vec<i64> = (0..dim)
        .map(|d| local.first_index()[d] - global.first_index()[d])
        .collect();
    let mut ix = [0usize; MAX_DIM];
    Some(
        (0..local.len())
            .map(|p| {
                local.unflatten(p, &mut ix[..dim]);
                zero.iter().any(|&d| {
                    let g = ix[d] as i64 + shift[d];
                    let n = global.shape()[d] as i64;
                    g < w as i64 || g >= n - w as i64
                })
            })
            .collect(),
    )
}

/// Which edge a global point lies on, in words ("the upper end of axis 0").
pub fn edge_name(global: &Grid, x: &[f64], half_width: usize) -> String {
    let dim = global.dim();
    if let Some(d) =
        (0..dim).find(|&d| global.boundary()[d] == Boundary::Zero && 2 * (half_width + 1) >= global.shape()[d])
    {
        return format!(
            "both ends of axis {d} (the stencil, 2m + 1 = {} points, spans the box's {} points on that axis, so every \
             point reads values beyond an edge)",
            2 * half_width + 1,
            global.shape()[d]
        );
    }
    let mut best = (f64::INFINITY, 0usize, false);
    for d in (0..dim).filter(|&d| global.boundary()[d] == Boundary::Zero) {
        let lo = global.coord(d, 0);
        let hi = global.coord(d, global.shape()[d] - 1);
        for (dist, upper) in [(x[d] - lo, false), (hi - x[d], true)] {
            if dist < best.0 {
                best = (dist, d, upper);
            }
        }
    }
    format!("the {} end of axis {}", if best.2 { "upper" } else { "lower" }, best.1)
}

/// The zero edge whose band (the points within the stencil's reach, `half_width` + 1 grid
/// spacings) holds `x`, named as [`edge_name`] names it; None when `x` is in no such band.
pub fn near_zero_edge(global: &Grid, x: &[f64], half_width: usize) -> Option<String> {
    let reach = (half_width + 1) as f64 * global.h();
    (0..global.dim())
        .filter(|&d| global.boundary()[d] == Boundary::Zero)
        .find_map(|d| {
            let lo = global.coord(d, 0);
            let hi = global.coord(d, global.shape()[d] - 1);
            if x[d] - lo <= reach {
                Some(format!("the lower end of axis {d}"))
            } else if hi - x[d] <= reach {
                Some(format!("the upper end of axis {d}"))
            } else {
                None
            }
        })
}

/// The guards' state during a solve (saved in checkpoints).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GuardState {
    /// The smoothness indicator at t = 0 (bits), once known.
    pub s0: Option<u64>,
    /// The kink indicator's reference, [`kink_reference`] at t = 0 (bits), once known
    /// (absent in checkpoints written before the indicator existed: it is then taken at the
    /// first check after the resume).
    #[serde(default)]
    pub kink0: Option<u64>,
    /// What fired so far.
    pub warnings: Vec<GuardWarning>,
}

impl GuardState {
    /// True if `kind` has fired.
    pub fn fired(&self, kind: GuardKind) -> bool {
        self.warnings.iter().any(|w| w.kind == kind)
    }
    /// S₀ (0 until it is known).
    pub fn s0_value(&self) -> f64 {
        self.s0.map_or(0.0, f64::from_bits)
    }
    /// The kink indicator's reference (None until it is known).
    pub fn kink_reference(&self) -> Option<f64> {
        self.kink0.map(f64::from_bits)
    }
    /// The smoothness threshold: max([`SMOOTHNESS_FLOOR`], [`SMOOTHNESS_GROWTH`] · S₀).
    pub fn smoothness_threshold(&self) -> f64 {
        (SMOOTHNESS_GROWTH * self.s0_value()).max(SMOOTHNESS_FLOOR)
    }
    /// The edge threshold: max([`EDGE_THRESHOLD`], [`EDGE_OVER_S0`] · S₀).
    pub fn edge_threshold(&self) -> f64 {
        (EDGE_OVER_S0 * self.s0_value()).max(EDGE_THRESHOLD)
    }
}

/// The kink indicator fires when the Hessian of the reconstruction, max_i ‖∇∇\[ρ\]_i‖,
/// exceeds this multiple of its reference at t = 0 (see [`kink_reference`] and the module
/// documentation): for ∂t ρ + H(∇ρ) = 0 the Hessian along the characteristic that kinks
/// first grows as 1/(1 − t/t*), so 10-fold growth is reached at 0.9 t*. Measured
/// (2026-12-24): on the files in `problems/` whose f is curved in ∇ρ, at their defaults, the
/// growth stays at 1.5 and below (hamilton_jacobi_2d; eikonal, Lyapunov ≤ 1.2); on Osher and
/// Shu's problem (problems/hj_osher_shu_1d.kpde) it is 2.0 at 0.5 t* and passes 10 at 0.93 t*
/// (h = 2⁻⁹, ε = 2⁻⁵) and 0.91 t* (h = 2⁻¹¹, ε = 2⁻⁶), at the first check after 0.9 t*; past
/// the kink it saturates near 50 and 100 there (a jump smoothed over ε). (The Burgers files,
/// where the indicator is off, would reach 6.5 at their defaults and 10 on the paper's
/// benchmark at h = 2⁻¹¹.)
pub const KINK_GROWTH: f64 = 10.0;
/// The reference is at least this fraction of max|∇\[ρ\]|/ε at t = 0, so that data with
/// (nearly) no curvature (linear or constant pieces) does not turn rounding into growth. A
/// jump of ∇ρ of size J smoothed over ε has a Hessian of about J/ε; at the floor, growth
/// beyond [`KINK_GROWTH`] means a jump of a tenth of max|∇ρ₀| at the least. Osher and Shu's
/// data sits above it (max|∇∇ρ₀| = π² against 0.01·π/ε ≤ 2.0 on the grids above).
pub const KINK_FLOOR: f64 = 1e-2;

/// The kink indicator's reference from the Hessian's maximum `a0` and the gradient's `g0` at
/// t = 0: max(a0, [`KINK_FLOOR`] · g0 / ε). Zero when the initial data is constant (the
/// indicator then stays off).
pub fn kink_reference(a0: f64, g0: f64, eps: f64) -> f64 {
    a0.max(KINK_FLOOR * g0 / eps)
}

/// The kink indicator's message.
pub fn kink_message(t: f64, x: &[f64], a: f64, reference: f64) -> String {
    format!(
        "the gradient is steepening towards a kink at t = {t:.6} near x = {x:?}: the Hessian of the \
         reconstruction, max‖∇∇[ρ]‖ = {a:.3e}, grew {:.1}-fold from {reference:.3e} at t = 0 (limit {KINK_GROWTH}×). \
         For a Hamilton–Jacobi equation it grows as 1/(1 − t/t*) towards the time t* where ∇ρ jumps (for a \
         conservation law such as Burgers, faster, towards a shock); past that time the scheme's output is not \
         the viscosity (or entropy) solution, so later values are not to be trusted",
        a / reference
    )
}

/// The edge guard's message.
pub fn edge_message(t: f64, x: &[f64], edge: &str, ratio: f64, threshold: f64) -> String {
    format!(
        "the solution reached {edge} of the box at t = {t:.6}, x = {x:?}: |ρ| there is {ratio:.2e} of max|ρ| \
         (threshold {threshold:.2e}). Beyond a zero edge the state is taken as zero, so from here on the \
         run solves a different problem; enlarge [domain] lower/upper, or use boundary = \"periodic\" if the \
         problem is periodic"
    )
}

/// The edge guard's message before the first step: the initial data itself is not small at
/// a zero edge (a periodic profile or a constant background on a zero box).
pub fn edge_start_message(x: &[f64], edge: &str, ratio: f64, threshold: f64) -> String {
    format!(
        "the initial data is {ratio:.2e} of max|ρ| at {edge} of the box (x = {x:?}; threshold {threshold:.0e} at \
         t = 0): on a zero axis the state is taken as zero beyond the edge, so the run solves another problem from \
         the start; make the box larger, or the axis periodic (boundary = \"periodic\") if the problem is"
    )
}

/// The smoothness guard's message.
pub fn smoothness_message(t: f64, x: &[f64], s: f64, s0: f64, threshold: f64) -> String {
    format!(
        "the solution stopped being smooth at t = {t:.6} near x = {x:?}: the grid-scale part the kernel filters \
         out, max|ρ_i − [ρ]_i|/max|ρ| = {s:.2e}, grew from {s0:.2e} at t = 0 past {threshold:.2e} — a shock or \
         kink is forming or the solution is no longer resolved at this eps; the scheme's error bound assumes a \
         smooth solution, so later values are not to be trusted"
    )
}

/// The gradient's steepness at local point `i`: the Frobenius norm of the Jacobian of ∇\[ρ\]
/// (the Hessian of the reconstruction), (Σ_{c, d} ((g_c(i + e_d) − g_c(i − e_d)) / 2h)²)^½ over
/// the gradient components c in `components` (`grad` is axis-major, `local.len()` values per
/// component) and every axis d. The norm does not change when the solution rotates. A
/// difference whose neighbour lies beyond the local grid (a zero axis' end, a block's edge)
/// or outside `usable` is left out.
pub fn steepness_at(local: &Grid, grad: &[f64], components: &[usize], usable: Option<&[bool]>, i: usize) -> f64 {
    let n = local.len();
    let dim = local.dim();
    let mut ix = [0usize; MAX_DIM];
    local.unflatten(i, &mut ix[..dim]);
    let mut sum = 0.0f64;
    for (d, &k) in ix[..dim].iter().enumerate() {
        let len = local.shape()[d];
        let stride = local.strides()[d];
        let (lo, hi) = match (k, local.periodic(d)) {
            (_, _) if len < 3 => continue,
            (0, false) => continue,
            (k, false) if k + 1 == len => continue,
            (0, true) => (i + (len - 1) * stride, i + stride),
            (k, true) if k + 1 == len => (i - stride, i - (len - 1) * stride),
            _ => (i - stride, i + stride),
        };
        if usable.is_some_and(|u| !u[lo] || !u[hi]) {
            continue;
        }
        for &c in components {
            let g = &grad[c * n..(c + 1) * n];
            let diff = g[hi] - g[lo];
            sum += diff * diff;
        }
    }
    sum.sqrt() / (2.0 * local.h())
}

/// max_i |a_i − b_i| and the first index attaining it, in parallel chunks merged in order
/// (a sequential scan's result: `>` keeps the first maximum, NaN never wins; −∞ when empty).
pub fn max_abs_difference(a: &[f64], b: &[f64]) -> (f64, usize) {
    use rayon::prelude::*;
    const CH: usize = 16384;
    assert_eq!(a.len(), b.len());
    a.par_chunks(CH)
        .zip(b.par_chunks(CH))
        .enumerate()
        .map(|(c, (a, b))| {
            let mut best = (f64::NEG_INFINITY, 0usize);
            for (k, (x, y)) in a.iter().zip(b).enumerate() {
                let v = (x - y).abs();
                if v > best.0 {
                    best = (v, c * CH + k);
                }
            }
            best
        })
        .collect::<Vec<_>>()
        .into_iter()
        .fold((f64::NEG_INFINITY, 0), |m, b| if b.0 > m.0 { b } else { m })
}

/// max over `points` (ascending) of max(|a_i|, |b_i|) and the first index attaining it, as
/// [`max_abs_difference`] scans.
pub fn max_abs_at(a: &[f64], b: &[f64], points: &[usize]) -> (f64, usize) {
    use rayon::prelude::*;
    points
        .par_chunks(16384)
        .map(|chunk| {
            let mut best = (f64::NEG_INFINITY, 0usize);
            for &i in chunk {
                let v = a[i].abs().max(b[i].abs());
                if v > best.0 {
                    best = (v, i);
                }
            }
            best
        })
        .collect::<Vec<_>>()
        .into_iter()
        .fold((f64::NEG_INFINITY, 0), |m, b| if b.0 > m.0 { b } else { m })
}

/// The largest [`steepness_at`] over the whole of `local` (no `usable` mask) and the first
/// index attaining it, the same values computed by lines along the last axis (in parallel):
/// an axis' offsets are worked out once per line instead of unflattening every point. Ties and
/// NaN behave as in a sequential scan (`>`: the first maximum wins, NaN never does), except
/// that the first index is that of the largest sum of squares, before the root.
pub fn max_steepness(local: &Grid, grad: &[f64], components: &[usize]) -> (f64, usize) {
    use rayon::prelude::*;
    let n = local.len();
    let dim = local.dim();
    let len = local.shape()[dim - 1];
    if n == 0 || len == 0 {
        return (f64::NEG_INFINITY, 0);
    }
    let lines = n / len;
    debug_assert_eq!(local.strides()[dim - 1], 1, "the last axis is contiguous");
    let scan = |line: usize, acc: &mut Vec<f64>| -> (f64, usize) {
        let base = line * len;
        let mut ix = [0usize; MAX_DIM];
        local.unflatten(base, &mut ix[..dim]);
        acc.clear();
        acc.resize(len, 0.0);
        for (d, &k) in ix[..dim].iter().enumerate() {
            let dlen = local.shape()[d];
            if dlen < 3 {
                continue;
            }
            let stride = local.strides()[d];
            let periodic = local.periodic(d);
            if d + 1 < dim {
                // One pair of neighbours' offsets for the whole line (k: the line's index on d).
                let (lo, hi) = match (k, periodic) {
                    (0, false) => continue,
                    (k, false) if k + 1 == dlen => continue,
                    (0, true) => (base + (dlen - 1) * stride, base + stride),
                    (k, true) if k + 1 == dlen => (base - stride, base - (dlen - 1) * stride),
                    _ => (base - stride, base + stride),
                };
                for &c in components {
                    let g = &grad[c * n..(c + 1) * n];
                    let (gl, gh) = (&g[lo..lo + len], &g[hi..hi + len]);
                    for ((a, l), h) in acc.iter_mut().zip(gl).zip(gh) {
                        let diff = h - l;
                        *a += diff * diff;
                    }
                }
            } else {
                // Along the line: the interior, then its two ends.
                for &c in components {
                    let g = &grad[c * n + base..c * n + base + len];
                    for ((a, l), h) in acc[1..len - 1].iter_mut().zip(&g[..len - 2]).zip(&g[2..]) {
                        let diff = h - l;
                        *a += diff * diff;
                    }
                    if periodic {
                        let diff = g[1] - g[len - 1];
                        acc[0] += diff * diff;
                        let diff = g[0] - g[len - 2];
                        acc[len - 1] += diff * diff;
                    }
                }
            }
        }
        // The root and the division are monotone, so they are taken of the largest sum only
        // (the same value; a tie they would create between unequal sums is left to the sums).
        let mut best = (f64::NEG_INFINITY, 0usize);
        for (k, &a) in acc.iter().enumerate() {
            if a > best.0 {
                best = (a, base + k);
            }
        }
        (best.0.sqrt() / (2.0 * local.h()), best.1)
    };
    let parts: Vec<(f64, usize)> = (0..lines)
        .into_par_iter()
        .with_min_len((4096 / len).max(1))
        .map_init(Vec::new, |acc, line| scan(line, acc))
        .collect();
    parts
        .into_iter()
        .fold((f64::NEG_INFINITY, 0), |a, b| if b.0 > a.0 { b } else { a })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_parallel_maxima_are_those_of_a_sequential_scan() {
        // Oracle: a plain loop. Lengths across the chunk size, a tie (the first wins), a NaN
        // (never wins) and an empty input.
        let n = 40_000;
        let a: Vec<f64> = (0..n).map(|i| ((i * 7919) % 1013) as f64 * 0.01 - 5.0).collect();
        let mut b: Vec<f64> = (0..n).map(|i| ((i * 104_729) % 997) as f64 * 0.01 - 5.0).collect();
        b[5] = f64::NAN;
        let scan = |pts: &mut dyn Iterator<Item = usize>, v: &dyn Fn(usize) -> f64| {
            let mut best = (f64::NEG_INFINITY, 0);
            for i in pts {
                if v(i) > best.0 {
                    best = (v(i), i);
                }
            }
            best
        };
        for len in [0, 1, 16_383, 16_384, 16_385, n] {
            let want = scan(&mut (0..len), &|i| (a[i] - b[i]).abs());
            assert_eq!(max_abs_difference(&a[..len], &b[..len]), want, "{len}");
            let points: Vec<usize> = (0..len).filter(|i| i % 3 != 1).collect();
            let want = scan(&mut points.iter().copied(), &|i| a[i].abs().max(b[i].abs()));
            assert_eq!(max_abs_at(&a, &b, &points), want, "{len}");
        }
    }

    #[test]
    fn the_line_wise_maximum_is_the_point_wise_one_bitwise() {
        // The oracle is steepness_at at every point, scanned in order: the same maximum, bit
        // for bit, at the same first index, on zero and periodic axes in 1, 2 and 3 dimensions
        // and with one or all gradient components.
        use Boundary::{Periodic, Zero};
        let cases: [(&[f64], &[Boundary]); 6] = [
            (&[1.0], &[Zero]),
            (&[1.0], &[Periodic]),
            (&[1.0, 0.75], &[Zero, Zero]),
            (&[1.0, 0.75], &[Periodic, Zero]),
            (&[1.0, 0.75], &[Zero, Periodic]),
            (&[0.5, 0.75, 0.625], &[Periodic, Zero, Periodic]),
        ];
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for (upper, boundary) in cases {
            let dim = upper.len();
            let lower = vec![0.0; dim];
            let g = Grid::with_boundary(&lower, upper, 0.0625, boundary).unwrap();
            let n = g.len();
            let grad: Vec<f64> = (0..dim * n).map(|_| next()).collect();
            let all: Vec<usize> = (0..dim).collect();
            for comps in [&all[..], &all[dim - 1..]] {
                let mut want = (f64::NEG_INFINITY, 0);
                for i in 0..n {
                    let v = steepness_at(&g, &grad, comps, None, i);
                    if v > want.0 {
                        want = (v, i);
                    }
                }
                let got = max_steepness(&g, &grad, comps);
                assert_eq!(got.0.to_bits(), want.0.to_bits(), "{boundary:?} {comps:?}");
                assert_eq!(got.1, want.1, "{boundary:?} {comps:?}");
            }
        }
    }

    #[test]
    fn steepness_is_the_frobenius_norm_of_the_hessian() {
        // ρ = a x² + b x y + c y²: ∇ρ = (2a x + b y, b x + 2c y) is linear, so central
        // differences are exact and the Hessian's norm is ((2a)² + 2b² + (2c)²)^½ everywhere.
        let (a, b, c) = (0.7, -1.3, 0.4);
        let g = Grid::new(&[-1.0, -1.0], &[1.0, 1.0], 0.125).unwrap();
        let n = g.len();
        let mut grad = vec![0.0; 2 * n];
        let mut p = [0.0; 2];
        for i in 0..n {
            g.point(i, &mut p);
            grad[i] = 2.0 * a * p[0] + b * p[1];
            grad[n + i] = b * p[0] + 2.0 * c * p[1];
        }
        let want = ((2.0 * a) * (2.0 * a) + 2.0 * b * b + (2.0 * c) * (2.0 * c)).sqrt();
        let centre = n / 2; // the origin (17 × 17 points)
        approx::assert_relative_eq!(
            steepness_at(&g, &grad, &[0, 1], None, centre),
            want,
            max_relative = 1e-12
        );
        // One component: its row of the Hessian.
        let row = ((2.0 * a) * (2.0 * a) + b * b).sqrt();
        approx::assert_relative_eq!(steepness_at(&g, &grad, &[0], None, centre), row, max_relative = 1e-12);
        // A corner of a zero box has no neighbours beyond the edge: nothing is differenced.
        assert_eq!(steepness_at(&g, &grad, &[0, 1], None, 0), 0.0);
        // Points outside `usable` are not read.
        let mut usable = vec![true; n];
        usable[centre + 1] = false;
        let without_y = ((2.0 * a) * (2.0 * a) + b * b).sqrt();
        approx::assert_relative_eq!(
            steepness_at(&g, &grad, &[0, 1], Some(&usable), centre),
            without_y,
            max_relative = 1e-12
        );
    }

    #[test]
    fn steepness_wraps_around_a_periodic_axis() {
        // g = sin 2πx on [0, 1): the difference across the wrap at x = 0 is that of the
        // periodic function, (sin 2πh − sin(−2πh)) / 2h.
        let h = 1.0 / 64.0;
        let g = Grid::with_boundary(&[0.0], &[1.0], h, &[Boundary::Periodic]).unwrap();
        let grad: Vec<f64> = (0..g.len())
            .map(|i| (2.0 * std::f64::consts::PI * g.coord(0, i)).sin())
            .collect();
        let want = (2.0 * std::f64::consts::PI * h).sin() / h;
        approx::assert_relative_eq!(steepness_at(&g, &grad, &[0], None, 0), want, max_relative = 1e-12);
        let last = g.len() - 1;
        approx::assert_relative_eq!(
            steepness_at(&g, &grad, &[0], None, last),
            steepness_at(&g, &grad, &[0], None, 1),
            max_relative = 1e-9
        );
    }

    #[test]
    fn the_kink_reference_has_a_floor_for_data_without_curvature() {
        assert_eq!(kink_reference(9.87, 3.0, 1.0 / 32.0), 9.87);
        // Linear data: no curvature; the floor is a tenth of the Hessian a jump of max|∇ρ₀|
        // smoothed over ε would have, divided by the growth limit.
        approx::assert_relative_eq!(kink_reference(0.0, 2.0, 0.25), KINK_FLOOR * 8.0);
        assert_eq!(kink_reference(0.0, 0.0, 0.25), 0.0);
    }
}
