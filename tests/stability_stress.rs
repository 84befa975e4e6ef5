//! Stability stress suite (seeded): the computed stable step keeps random transport and
//! Burgers-type problems stable in 1–3 D, long transport runs do not gain L2 norm, and a
//! step far above the estimate is stopped as a blow-up before anything non-finite appears.

use kpde::metrics::l2h;
use kpde::problem::load::{load_str, Loaded, Overrides};
use kpde::solve::{initial_stable_step, solve, Discretisation, SolveError, SolveOptions, TimeStep};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn load(text: &str) -> Loaded {
    load_str(text, "generated.kpde", &Overrides::default()).unwrap_or_else(|e| panic!("{e}\n{text}"))
}

fn scheme(l: &Loaded) -> Discretisation {
    l.discretisation()
}

fn run(l: &Loaded, time_step: TimeStep) -> Result<kpde::solve::Solution, SolveError> {
    let options = SolveOptions {
        tableau: l.tableau.clone(),
        time_step,
        ..SolveOptions::default()
    };
    solve(&l.problem, &scheme(l), &options)
}

const COORDS: [&str; 3] = ["x", "y", "z"];

/// A random linear transport problem: ∂t ρ + a(x)·∇ρ = 0 with constant or variable speed.
/// Returns the file, the amplitude, and a bound on how far the bump (radius 0.4, at the
/// origin) can reach by t_end, kernel width included, measured from the box's edge
/// (negative: inside).
///
/// With a reproducing kernel when `reproducing`: eps/h and P drawn from the combinations
/// that are solvable and that users would pick (3–5 in 1-D with P = 4 or 6, 3–4 in 2-D with
/// P = 4 or 5, 3 in 3-D with P = 4).
fn transport_problem_with(rng: &mut ChaCha8Rng, dim: usize, reproducing: bool) -> (String, f64, f64) {
    let mut travel = 0.0f64;
    let amplitude = 10f64.powf(rng.gen_range(-1.0..1.0));
    let mut terms = Vec::new();
    for d in 0..dim {
        let c = COORDS[d];
        let a0: f64 = rng.gen_range(-1.5..1.5);
        let variable = rng.gen_bool(0.5);
        travel = travel.max((a0.abs() + if variable { 0.5 } else { 0.0 }) * 0.4);
        let speed = if !variable {
            format!("{a0}")
        } else {
            // Variable speed, bounded by |a0| + 0.5.
            let other = COORDS[(d + 1) % dim];
            format!("({a0} + 0.5*sin(3*{other} + {}))", rng.gen_range(0.0..6.0))
        };
        terms.push(format!("{speed}*rho_{c}"));
    }
    let r2: Vec<String> = (0..dim).map(|d| format!("{}^2", COORDS[d])).collect();
    let (h, ratio, kernel) = if reproducing {
        let p = match dim {
            1 => [4, 6][rng.gen_range(0..2)],
            2 => [4, 5][rng.gen_range(0..2)],
            _ => 4,
        };
        let (h, ratio) = match dim {
            1 => (2f64.powi(-7), [3.0, 4.0, 5.0][rng.gen_range(0..3)]),
            2 => (2f64.powi(-5), [3.0, 3.5, 4.0][rng.gen_range(0..3)]),
            _ => (2f64.powi(-4), 3.0),
        };
        (h, ratio, format!("[kernel]\nreproduce = {p}\n"))
    } else {
        let (h, ratio) = match dim {
            1 => (2f64.powi(-8), [8.0, 10.0, 12.0, 16.0, 24.0][rng.gen_range(0..5)]),
            2 => (2f64.powi(-5), [8.0, 10.0, 12.0][rng.gen_range(0..3)]),
            _ => (2f64.powi(-4), [8.0, 9.0][rng.gen_range(0..2)]),
        };
        (h, ratio, String::new())
    };
    let eps = h * ratio;
    // [−2, 2]ⁿ in 1-D and 2-D, where the bump can travel 0.8 and stay inside; [−1, 1]³ keeps
    // 3-D cheap (there the guards are not required to stay silent).
    let half = if dim < 3 { 2.0 } else { 1.0 };
    let box_ = vec![format!("{}", -half); dim].join(", ");
    let box_up = vec![format!("{half}"); dim].join(", ");
    let text = format!(
        "dim = {dim}\n[pde]\nf = \"{}\"\ninitial = \"{amplitude}*max(0, 1 - ({})/0.16)^5\"\n\
         [domain]\nlower = [{box_}]\nupper = [{box_up}]\nt_end = 0.4\n\
         [discretisation]\nh = {h}\neps = {eps}\n{kernel}",
        terms.join(" + "),
        r2.join(" + ")
    );
    (text, amplitude, 0.4 + travel + eps - half)
}

#[test]
fn random_transport_problems_stay_stable_with_the_default_cfl() {
    random_transport(false, 20261212);
}

#[test]
fn random_transport_problems_with_reproducing_kernels_stay_stable_with_the_default_cfl() {
    random_transport(true, 20261224);
}

fn random_transport(reproducing: bool, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut silent = 0;
    for case in 0..15 {
        let dim = 1 + case % 3;
        let (text, amplitude, reach) = transport_problem_with(&mut rng, dim, reproducing);
        let l = load(&text);
        assert_eq!(l.kernel_settings.reproduce > 0, reproducing);
        let sol = run(&l, l.step).unwrap_or_else(|e| panic!("case {case}: {e}\n{text}"));
        let max = sol.state.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        // Transport does not amplify: a blow-up would be a factor 100 and growing.
        assert!(
            max <= 1.5 * amplitude,
            "case {case}: max |rho| {max} vs amplitude {amplitude}\n{text}"
        );
        assert!(sol.steps >= 2, "case {case}");
        // The validity guards: silent when the bump cannot come within ε of the box's edge
        // (reach bounds every axis's excursion; the band starts ε inside the edge, and a
        // further ε of margin covers the scheme's smoothed tails); a bump that can may warn.
        if reach < -2.0 * l.eps {
            silent += 1;
            // The initial check may fire: some draws put ε near the bump's radius (case 13
            // of the plain seed: ε = 0.375 on a bump of radius 0.4, S₀ = 7.0e-2), which it
            // is right to report; it must then be that figure, above its limit.
            let s0 = sol.initial_reconstruction.unwrap();
            for w in &sol.warnings {
                assert!(
                    w.kind == kpde::guards::GuardKind::Initial && s0 > kpde::guards::INITIAL_LIMIT,
                    "case {case}: {:?}\n{text}",
                    sol.warnings
                );
                assert!(w.message.contains("eps is too large"), "case {case}: {}", w.message);
            }
        }
    }
    // Enough of the cases stay inside to test the silence (the 1-D and 2-D ones).
    assert!(silent >= 5, "only {silent} cases stayed inside the box");
}

#[test]
fn burgers_amplitudes_up_to_the_edge_of_the_estimate() {
    // ρ = A ψ(x + t) solves ∂t ρ − ρ ρx = A ψ'(1 − A ψ): characteristic speeds up to A.
    for amplitude in [0.5, 2.0, 5.0] {
        let text = format!(
            "dim = 1\n[pde]\nf = \"-rho*rho_x - {amplitude}*dpsi(x + t)*(1 - {amplitude}*psi(x + t))\"\n\
             initial = \"{amplitude}*psi(x)\"\nexact = \"{amplitude}*psi(x + t)\"\n\
             [functions]\n\"psi(s)\" = \"max(0, 1 - s^2)^5\"\n\"dpsi(s)\" = \"diff(psi(s), s)\"\n\
             [domain]\nlower = [-2.5]\nupper = [1.5]\nt_end = 1.0\n\
             [discretisation]\nh = \"2^-9\"\neps = \"2^-5\"\n[time]\ncfl = 0.95\n"
        );
        let l = load(&text);
        let sol = run(&l, l.step).unwrap_or_else(|e| panic!("A = {amplitude}: {e}"));
        assert!(sol.warnings.is_empty(), "A = {amplitude}: {:?}", sol.warnings);
        let e = sol.errors.unwrap();
        // Stable and accurate: at this resolution the error is a small fraction of A.
        assert!(
            e.linf_error < 1e-2 * amplitude,
            "A = {amplitude}: linf_error {}",
            e.linf_error
        );
        // The step follows the speed: larger A, smaller dt.
        let st = sol.stable.unwrap();
        assert!(
            (st.max_d_grad[0] - amplitude).abs() < 0.05 * amplitude,
            "{:?}",
            st.max_d_grad
        );
    }
}

#[test]
fn long_transport_runs_do_not_gain_l2_norm() {
    // 1-D: a bump of diameter 0.25 carried 20 diameters; 2-D: three turns of a rotation.
    let cases = [
        (
            // ∂tρ − ρ_x = 0 carries the bump left, from 4.75 to −0.25. (Until the edge guard
            // existed this read f = rho_x, which carried it right and out of the box at
            // t ≈ 0.75; the zero extension kept the mass piled at the edge, so the norm checks
            // below passed without testing a long transport.) The box reaches to −1 so that
            // the bump's smoothed tails at t = 5 stay clear of the band within ε of the edge.
            "dim = 1\n[pde]\nf = \"-rho_x\"\ninitial = \"max(0, 1 - (x - 4.75)^2/0.015625)^5\"\n\
             [domain]\nlower = [-1.0]\nupper = [5.5]\nt_end = 5.0\n\
             [discretisation]\nh = \"2^-7\"\neps = \"2^-4\"\n[time]\ncfl = 0.95\n",
            1,
        ),
        (
            "dim = 2\n[pde]\nf = \"-y*rho_x + x*rho_y\"\ninitial = \"max(0, 1 - ((x - 0.5)^2 + y^2)/0.16)^5\"\n\
             [domain]\nlower = [-1.5, -1.5]\nupper = [1.5, 1.5]\nt_end = 18.84955592153876\n\
             [discretisation]\nh = \"2^-5\"\neps = \"2^-2\"\n[time]\ncfl = 0.95\n",
            2,
        ),
    ];
    // The same runs with reproducing kernels at eps/h = 4 (1-D, P = 6) and 3 (2-D, P = 5).
    let reproducing = [
        cases[0]
            .0
            .replace("eps = \"2^-4\"", "eps = \"2^-5\"\n[kernel]\nreproduce = 6"),
        cases[1]
            .0
            .replace("eps = \"2^-2\"", "eps = \"3*2^-5\"\n[kernel]\nreproduce = 5"),
    ];
    let all = cases
        .iter()
        .map(|(t, d)| (t.to_string(), *d))
        .chain(reproducing.iter().zip([1, 2]).map(|(t, d)| (t.clone(), d)));
    for (text, dim) in all {
        let text = text.as_str();
        let l = load(text);
        let n0: Vec<f64> = {
            // Initial coefficients through a zero-length solve would be circular; evaluate ρ₀.
            let g = l.problem.grid(l.h).unwrap();
            let mut x = vec![0.0; dim];
            (0..g.len())
                .map(|i| {
                    g.point(i, &mut x);
                    l.problem.initial.at(0.0, &x)
                })
                .collect()
        };
        let before = l2h(&n0, l.h, dim);
        let sol = run(&l, l.step).unwrap();
        let after = l2h(&sol.state, l.h, dim);
        let kind = l.kernel_settings.reproduce;
        assert!(sol.warnings.is_empty(), "{dim}-D, P {kind}: {:?}", sol.warnings);
        assert!(after <= 1.01 * before, "{dim}-D, P {kind}: L2 norm {before} → {after}");
        // The scheme is dissipative but not absurdly so.
        assert!(after > 0.3 * before, "{dim}-D: L2 norm {before} → {after}");
    }
}

#[test]
fn three_times_the_estimate_is_stopped_before_any_nan() {
    // The plain kernels of the files, and reproducing ones at eps/h = 4 (1-D, P = 6) and 3
    // (2-D, P = 5).
    for (text, name, p) in [
        (std::fs::read_to_string("problems/burgers.kpde").unwrap(), "burgers", 0),
        (
            std::fs::read_to_string("problems/transport_rotation_2d.kpde").unwrap(),
            "rotation",
            0,
        ),
        (std::fs::read_to_string("problems/burgers.kpde").unwrap(), "burgers", 6),
        (
            std::fs::read_to_string("problems/transport_rotation_2d.kpde").unwrap(),
            "rotation",
            5,
        ),
    ] {
        let (h, eps) = match (name, p) {
            ("burgers", 0) => ("2^-10", "2^-6"),
            ("burgers", _) => ("2^-10", "4*2^-10"),
            (_, 0) => ("2^-5", "2^-2"),
            _ => ("2^-5", "3*2^-5"),
        };
        let ov = Overrides {
            h: Some(h.into()),
            eps: Some(eps.into()),
            set: vec![format!("kernel.reproduce={p}")],
            ..Default::default()
        };
        let l = load_str(&text, name, &ov).unwrap();
        let name = format!("{name}, P = {p}");
        let est = initial_stable_step(&l.problem, &scheme(&l), &l.tableau).unwrap().dt;
        match run(&l, TimeStep::Fixed(3.0 * est)) {
            Err(SolveError::BlowUp {
                value, last, stable_dt, ..
            }) => {
                assert!(value.is_finite(), "{name}: the growth check fires before overflow");
                assert!(last.state.iter().all(|v| v.is_finite()), "{name}");
                assert_eq!(stable_dt, Some(est));
            }
            other => panic!("{name}: expected a blow-up, got {other:?}"),
        }
        // and at 0.9 × the estimate the same run succeeds
        run(&l, TimeStep::Fixed(0.9 * est)).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}
