//! The error estimate and `--tol`, against the exact solutions of the problem files.
//!
//! The estimate never sees the exact solution; the tests compare it with the exact
//! `linf_error_final` the same run computes.

use kpde::problem::load::{load_file, load_str, Overrides};
use kpde::run::{Cancel, Quiet, Run, Settings};
use std::path::{Path, PathBuf};
use std::process::Command;

const KPDE: &str = env!("CARGO_BIN_EXE_kpde");

fn problems() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems");
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "kpde"))
        .collect();
    v.sort();
    v
}

/// A problem file's text without its `exact` line.
fn without_exact(text: &str) -> String {
    text.lines()
        .filter(|l| !l.trim_start().starts_with("exact"))
        .map(|l| format!("{l}\n"))
        .collect()
}

fn settings() -> Settings {
    Settings {
        threads: Some(2),
        ..Settings::default()
    }
}

/// (true linf_error_final, the estimate) of a run of `path` with `overrides` (no output files).
fn run(path: &Path, overrides: Overrides) -> (Option<f64>, kpde::accuracy::ErrorEstimate) {
    try_run(path, overrides).expect("the solve succeeds")
}

/// [`run`], or None when the solve fails.
fn try_run(path: &Path, overrides: Overrides) -> Option<(Option<f64>, kpde::accuracy::ErrorEstimate)> {
    let mut loaded = load_file(path, &overrides).unwrap();
    loaded.output = None;
    let run = Run::new(loaded, overrides, settings(), None, 1).unwrap();
    let s = run.execute(&mut Quiet, &Cancel::new()).ok()?;
    Some((s.linf_error_final, s.error_estimate.expect("an estimate by default")))
}

#[test]
fn the_estimate_holds_on_every_problem_file() {
    let mut vouched = Vec::new();
    let mut report = Vec::new();
    let mut burgers = None;
    for path in problems() {
        let (truth, est) = run(&path, Overrides::default());
        let truth = truth.expect("every problem file has an exact solution");
        let value = est
            .value
            .unwrap_or_else(|| panic!("{}: no estimate: {:?}", path.display(), est.note));
        let ratio = value / truth;
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        report.push(format!(
            "{name}: true {truth:.3e}, estimate {value:.3e} (×{ratio:.2}), vouched {}, work share {:.3}, seconds share {:.2}",
            est.vouched, est.work_share, est.share_of_run
        ));
        // Within 3x on every file, vouched for or not (issue 44; measured 2026-12-25:
        // 0.83x to 1.13x).
        assert!((1.0 / 3.0..=3.0).contains(&ratio), "{}", report.join("\n"));
        if est.vouched {
            vouched.push(name.clone());
        } else {
            assert!(est.note.is_some(), "an estimate not vouched for says why");
        }
        if name == "burgers.kpde" {
            burgers = Some((ratio, est.vouched));
        }
        // The cost, as work (points × right-hand sides × taps) rather than seconds: a
        // wall-clock share of runs this short moves with the machine's load and with fixed
        // costs such as compiling f; the seconds are reported, and measured in BENCHMARKS.md.
        // Measured 2026-12-25: 0.079 to 0.135 (burgers_b, whose corrected reference takes
        // steps 2x shorter than the plain stencil's).
        assert!(
            est.work_share <= 0.15,
            "{name}: the estimate's work is {:.1} % of the run's\n{}",
            100.0 * est.work_share,
            report.join("\n")
        );
    }
    eprintln!("{}", report.join("\n"));
    // The main job: vouched for and within 2x (measured: 0.96x).
    let (ratio, ok) = burgers.expect("problems/burgers.kpde is in the directory");
    assert!(
        ok && (0.5..=2.0).contains(&ratio),
        "burgers.kpde: ×{ratio:.2}, vouched {ok}"
    );
    // Vouched for on at least 10 files (measured: 11 of 13; transport_3d and
    // transport_rotation_2d, with errors of 8 % and 11 % of their solutions, are not).
    assert!(
        vouched.len() >= 10,
        "vouched on {} files only:\n{}",
        vouched.len(),
        report.join("\n")
    );
}

#[test]
fn the_estimate_of_a_reproducing_run_holds_on_every_problem_file() {
    // reproduce = 6 at each file's (h, eps): a reference of degree 8 at 4h or coarser (1-D)
    // or 2h (2-D, 3-D) where one exists, else the run's own path.
    let mut report = Vec::new();
    let mut vouched = 0;
    for path in problems() {
        let ov = Overrides {
            set: vec!["kernel.reproduce=6".into()],
            ..Overrides::default()
        };
        let (truth, est) = run(&path, ov);
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let ratio = est.value.expect("an estimate") / truth.unwrap();
        report.push(format!(
            "{name}: ×{ratio:.2}, vouched {}, reference {:?}, work share {:.3}",
            est.vouched, est.reference_difference, est.work_share
        ));
        // Measured 2026-12-25: 0.66x to 1.84x; without the reference 0.39x to 8.86x.
        assert!((1.0 / 3.0..=3.0).contains(&ratio), "{}", report.join("\n"));
        vouched += usize::from(est.vouched);
        assert!(est.work_share <= 0.15, "{}", report.join("\n"));
    }
    eprintln!("{}", report.join("\n"));
    // Measured: 8 of 13 (without the reference: 1).
    assert!(vouched >= 7, "{vouched} vouched:\n{}", report.join("\n"));
}

#[test]
fn an_estimate_far_off_is_not_vouched_for() {
    // eikonal_regularised_2d at twice its eps (eps/h = 32): the estimate is 4.4x the truth
    // (measured 2026-12-25), and the reference's path shows an exponent of 2.0 against the
    // model's 6: not vouched for.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems/eikonal_regularised_2d.kpde");
    let ov = Overrides {
        eps: Some("2^-2".into()),
        ..Overrides::default()
    };
    let (truth, est) = run(&path, ov);
    let ratio = est.value.unwrap() / truth.unwrap();
    assert!(ratio > 3.0, "the case is meant to be far off: ×{ratio:.2}");
    assert!(!est.vouched, "×{ratio:.2} vouched for: {est:?}");
    assert!(
        est.note.as_deref().unwrap_or("").contains("observed exponent"),
        "{:?}",
        est.note
    );
}

#[test]
fn a_plain_run_without_room_for_a_reference_has_no_estimate_and_says_why() {
    // eps/h = 4: the reference at (2h, eps) would have eps/h = 2, three taps in 1-D, too few
    // for the four moment conditions of degree < 4.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems/burgers_periodic_1d.kpde");
    let ov = Overrides {
        h: Some("2^-9".into()),
        eps: Some("2^-7".into()),
        ..Overrides::default()
    };
    let (_, est) = run(&path, ov);
    assert_eq!(est.value, None);
    assert!(!est.vouched);
    let note = est.note.unwrap_or_default();
    assert!(note.contains("eps/h = 4.00") && note.contains("eps/h = 2.00"), "{note}");
}

/// A sweep over each problem file's (h, ε), plain and with reproduce = 6: h × {½ (1-D only),
/// 1, 2, 4}, ε × {½, 1, 2}, where 4 ≤ eps/h ≤ 64. About four minutes on two cores:
/// `cargo test --release --test accuracy -- --ignored --nocapture`.
#[test]
#[ignore]
fn the_estimate_is_never_vouched_for_far_from_the_truth_over_a_sweep() {
    for reproduce in [0, 6] {
        let (mut vouched, mut refused, mut none, mut report, mut far) = (0, 0, 0, Vec::new(), Vec::new());
        for path in problems() {
            let base = load_file(&path, &Overrides::default()).unwrap();
            let (h0, e0, dim) = (base.h, base.eps, base.problem.dim);
            for hf in [0.5, 1.0, 2.0, 4.0] {
                for ef in [0.5, 1.0, 2.0] {
                    let (h, eps) = (h0 * hf, e0 * ef);
                    if (hf < 1.0 && dim > 1) || !(4.0..=64.0).contains(&(eps / h)) {
                        continue;
                    }
                    let ov = Overrides {
                        h: Some(format!("{h:e}")),
                        eps: Some(format!("{eps:e}")),
                        set: vec![format!("kernel.reproduce={reproduce}")],
                        ..Overrides::default()
                    };
                    // A failed solve (eikonal_regularised_2d at 2h, ε/2 blows up) is not the
                    // estimate's business.
                    let Some((truth, est)) = try_run(&path, ov) else {
                        continue;
                    };
                    let name = path.file_name().unwrap().to_string_lossy().into_owned();
                    let Some(value) = est.value else {
                        none += 1;
                        report.push(format!("{name} h×{hf} ε×{ef}: none ({:?})", est.note));
                        continue;
                    };
                    let ratio = value / truth.unwrap();
                    report.push(format!(
                        "{name} h×{hf} ε×{ef}: ×{ratio:.2}, vouched {}, work {:.3}",
                        est.vouched, est.work_share
                    ));
                    if est.vouched {
                        vouched += 1;
                        // Measured 2026-12-25: plain 0.78x to 1.17x over 77 vouched estimates,
                        // held to 2x; reproducing 0.39x to 1.85x over 40, held to the 3x
                        // (0.39x: eikonal_regularised_2d at 2h, eps/h = 8, its own base: no
                        // reference of degree 8 exists at eps/h = 4 in 2-D).
                        let bound = if reproduce == 0 { 2.0 } else { 3.0 };
                        if !(1.0 / bound..=bound).contains(&ratio) {
                            far.push(report.last().unwrap().clone());
                        }
                    } else {
                        refused += 1;
                    }
                }
            }
        }
        eprintln!(
            "reproduce = {reproduce}:\n{}\n{vouched} vouched, {refused} not, {none} none",
            report.join("\n")
        );
        assert!(
            far.is_empty(),
            "vouched for too far from the truth:\n{}",
            far.join("\n")
        );
        // Much of the sweep is vouched for (measured: plain 77 vouched, 19 not, 21 none at
        // eps/h = 4; reproducing 40 vouched, 78 not), so the assertion above is not met by
        // vouching for nothing.
        assert!(
            vouched >= if reproduce == 0 { 60 } else { 30 },
            "{vouched} vouched only"
        );
    }
}

#[test]
fn the_estimate_does_not_use_the_exact_solution() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems/transport_periodic_1d.kpde");
    let text = std::fs::read_to_string(&path).unwrap();
    let stripped = without_exact(&text);
    assert_ne!(stripped, text, "the file has an exact line to remove");
    let mut loaded = load_str(&stripped, "stripped.kpde", &Overrides::default()).unwrap();
    assert!(loaded.problem.exact.is_none());
    loaded.output = None;
    let r = Run::new(loaded, Overrides::default(), settings(), None, 1).unwrap();
    let s = r.execute(&mut Quiet, &Cancel::new()).unwrap();
    let without = s.error_estimate.unwrap();
    let (_, with) = run(&path, Overrides::default());
    assert_eq!(without.value, with.value);
    assert!(without.value.is_some_and(|v| v > 0.0));
}

#[test]
fn no_estimate_turns_it_off_and_the_results_do_not_change() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems/transport_periodic_1d.kpde");
    let mut a = load_file(&path, &Overrides::default()).unwrap();
    a.output = None;
    let off = Run::new(
        a,
        Overrides::default(),
        Settings {
            estimate: false,
            ..settings()
        },
        None,
        1,
    )
    .unwrap()
    .execute(&mut Quiet, &Cancel::new())
    .unwrap();
    assert!(off.error_estimate.is_none());
    let mut b = load_file(&path, &Overrides::default()).unwrap();
    b.output = None;
    let on = Run::new(b, Overrides::default(), settings(), None, 1)
        .unwrap()
        .execute(&mut Quiet, &Cancel::new())
        .unwrap();
    assert_eq!(
        off.solution.state, on.solution.state,
        "the estimate leaves the run alone"
    );
    assert_eq!(off.linf_error_final, on.linf_error_final);
}

fn kpde(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(KPDE).args(args).output().unwrap();
    (
        o.status.code().unwrap(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn problem(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("problems")
        .join(name)
        .display()
        .to_string()
}

#[test]
fn tol_reaches_the_tolerance_on_the_periodic_problems() {
    // The cheap files (a second or less per run); BENCHMARKS.md has the others.
    for (name, tol) in [
        ("burgers_periodic_1d.kpde", 1e-5),
        ("transport_periodic_1d.kpde", 1e-3),
        ("transport_periodic_1d.kpde", 1e-5),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().display().to_string();
        let t = format!("{tol:e}");
        let (code, stdout, stderr) = kpde(&["run", &problem(name), "--tol", &t, "--json", "--out", &out]);
        assert_eq!(code, 0, "{stderr}");
        let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let achieved = s["linf_error_final"].as_f64().unwrap();
        assert!(
            achieved <= 3.0 * tol,
            "{name} --tol {tol}: achieved {achieved:e}\n{stdout}"
        );
        let plan = &s["tolerance"];
        assert_eq!(plan["h"], s["h"], "the run uses the chosen h");
        assert_eq!(plan["eps"], s["eps"]);
        assert!(
            plan["pilots"].as_array().unwrap().len() >= 6,
            "two levels of pilots at least"
        );
        for key in ["predicted_error", "predicted_seconds", "pilot_seconds"] {
            assert!(plan[key].as_f64().unwrap() > 0.0, "{key}");
        }
        assert!(plan["model"]["c1"].as_f64().unwrap() > 0.0);
        assert!(
            s["total_seconds"].as_f64().unwrap()
                >= s["wall_seconds"].as_f64().unwrap() + plan["pilot_seconds"].as_f64().unwrap()
        );
        assert!(s["error_estimate"]["value"].as_f64().is_some());
    }
}

#[test]
fn tol_without_an_exact_solution_plans_from_estimates() {
    let path = Path::new(&problem("transport_periodic_1d.kpde")).to_path_buf();
    let text = std::fs::read_to_string(&path).unwrap();
    let stripped = without_exact(&text);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("noexact.kpde");
    std::fs::write(&file, stripped).unwrap();
    let tol = 1e-4;
    let (code, stdout, stderr) = kpde(&[
        "run",
        &file.display().to_string(),
        "--tol",
        "1e-4",
        "--json",
        "--out",
        &dir.path().join("o").display().to_string(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert!(s["linf_error_final"].is_null(), "no exact solution, no error");
    let pilots = s["tolerance"]["pilots"].as_array().unwrap();
    assert!(pilots.iter().all(|p| p["error_source"] == "estimated"));
    // The truth for the chosen (h, ε) and kernel, from the file with its exact solution.
    let (h, eps) = (
        s["h"].as_f64().unwrap().to_string(),
        s["eps"].as_f64().unwrap().to_string(),
    );
    let kernel = format!("kernel.reproduce={}", s["kernel"]["reproduce"]);
    assert_eq!(
        s["kernel"]["reproduce"], s["tolerance"]["reproduce"],
        "the run uses the chosen kernel"
    );
    let (code, stdout, stderr) = kpde(&[
        "run",
        &path.display().to_string(),
        "--h",
        &h,
        "--eps",
        &eps,
        "--set",
        &kernel,
        "--json",
        "--no-estimate",
        "--out",
        &dir.path().join("t").display().to_string(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let t: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let achieved = t["linf_error_final"].as_f64().unwrap();
    assert!(achieved <= 3.0 * tol, "achieved {achieved:e} at h = {h}, eps = {eps}");
}

#[test]
fn check_prints_the_plan_without_the_final_solve() {
    let (code, stdout, stderr) = kpde(&["check", &problem("transport_periodic_1d.kpde"), "--tol", "1e-5"]);
    assert_eq!(code, 0, "{stderr}");
    let line = stdout
        .lines()
        .find(|l| l.starts_with("--tol"))
        .unwrap_or_else(|| panic!("{stdout}"));
    assert!(line.contains("pilots"), "{line}");
    assert!(line.contains("predicted error"), "{line}");
}

#[test]
fn bad_tolerances_are_refused_with_exit_2() {
    for bad in ["0", "-1e-5", "inf", "nan", "abc"] {
        let (code, _, stderr) = kpde(&[
            "run",
            &problem("transport_periodic_1d.kpde"),
            "--tol",
            bad,
            "--out",
            "/tmp/never",
        ]);
        assert_eq!(code, 2, "--tol {bad}: {stderr}");
        assert!(stderr.contains("--tol"), "--tol {bad}: {stderr}");
    }
    // In the file: the key and the value are named.
    let text = std::fs::read_to_string(problem("transport_periodic_1d.kpde"))
        .unwrap()
        .replacen("[discretisation]", "[discretisation]\ntol = -3", 1);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.kpde");
    std::fs::write(&file, text).unwrap();
    let (code, _, stderr) = kpde(&["check", &file.display().to_string()]);
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("discretisation.tol") && stderr.contains("-3"),
        "{stderr}"
    );
}

#[test]
fn a_tolerance_beyond_the_memory_limit_is_refused_with_what_it_needs() {
    // A limit the file's own run fits (≈ 379 KiB with its two snapshot buffers) and the
    // plan for 1e-11 does not (the reproducing stencil P = 6 at h ≈ 2.3e-4, ≈ 1.6 MiB; the
    // plain kernel's plan for 1e-7 needed ≈ 10⁵ points, but the planner now picks the
    // reproducing stencil there, at 432 points).
    let (code, _, stderr) = kpde(&[
        "check",
        &problem("transport_periodic_1d.kpde"),
        "--tol",
        "1e-11",
        "--max-memory",
        "0.0005",
    ]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("--tol 1e-11 needs h ="), "{stderr}");
    assert!(stderr.contains("more than the limit"), "{stderr}");
}

#[test]
fn bench_marks_the_point_tol_chose() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().display().to_string();
    let (code, stdout, stderr) = kpde(&[
        "bench",
        &problem("transport_periodic_1d.kpde"),
        "--h",
        "2^-9,2^-10",
        "--eps",
        "2^-5,2^-6",
        "--tol",
        "1e-4",
        "--out",
        &out,
    ]);
    assert_eq!(code, 0, "{stderr}");
    let line = stdout
        .lines()
        .find(|l| l.starts_with("--tol 1e-4:"))
        .unwrap_or_else(|| panic!("{stdout}"));
    assert!(line.contains("pilots") && line.contains("red triangle"), "{line}");
    // The chosen run's error, as printed, meets the tolerance within 3×.
    let err: f64 = line
        .split("linf_error ")
        .nth(1)
        .unwrap()
        .split(';')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(err <= 3e-4, "{line}");
    assert!(dir.path().join("bench.png").is_file());
}

#[test]
fn pilots_and_companions_side_by_side_give_what_one_after_another_gives() {
    // On two threads a level's pilots and the estimate's companions run side by side, one
    // thread each (small grids); on one thread, one after another. The solves are the same,
    // so everything but their seconds must be too.
    fn strip(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(m) => {
                m.retain(|k, _| !k.contains("seconds") && k != "share_of_run" && k != "threads");
                m.values_mut().for_each(strip);
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    for (name, tol) in [
        ("eikonal_regularised_2d.kpde", "1e-3"),
        ("transport_periodic_1d.kpde", "1e-5"),
    ] {
        let runs: Vec<serde_json::Value> = ["1", "2"]
            .iter()
            .map(|threads| {
                let dir = tempfile::tempdir().unwrap();
                let out = dir.path().display().to_string();
                let (code, stdout, stderr) = kpde(&[
                    "run",
                    &problem(name),
                    "--tol",
                    tol,
                    "--threads",
                    threads,
                    "--json",
                    "--out",
                    &out,
                ]);
                assert_eq!(code, 0, "{stderr}");
                let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
                assert!(s["error_estimate"]["companions"].as_array().unwrap().len() == 2);
                s
            })
            .collect();
        let (mut one, mut two) = (runs[0].clone(), runs[1].clone());
        for s in [&mut one, &mut two] {
            strip(s);
        }
        assert_eq!(one["tolerance"], two["tolerance"], "{name}: the plans");
        assert_eq!(one["error_estimate"], two["error_estimate"], "{name}: the estimates");
        assert_eq!(one["linf_error_final"], two["linf_error_final"], "{name}");
    }
}

#[test]
fn side_by_side_returns_every_result_once_in_the_order_asked() {
    for jobs in [1, 2, 5] {
        for n in 0..7 {
            let calls = std::sync::atomic::AtomicUsize::new(0);
            let got = kpde::solve::side_by_side(jobs, n, |k| {
                calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                (k, std::thread::current().id())
            });
            assert_eq!(calls.into_inner(), n, "jobs {jobs}, n {n}: each index once");
            assert_eq!(got.iter().map(|g| g.0).collect::<Vec<_>>(), (0..n).collect::<Vec<_>>());
            let threads: std::collections::HashSet<_> = got.iter().map(|g| g.1).collect();
            if jobs == 1 {
                assert!(threads.len() <= 1, "one job: the caller's thread alone");
            }
        }
    }
}

#[test]
fn errors_at_t_end_alone_are_the_final_errors_of_a_run_tracked_at_every_step() {
    // The pilots compare with the exact solution at t_end only. Their final figures must be
    // those of the same solve tracked at every step, bitwise, and so must the state.
    for name in ["burgers_periodic_1d.kpde", "eikonal_regularised_2d.kpde"] {
        let l = load_file(Path::new(&problem(name)), &Overrides::default()).unwrap();
        let disc = l.discretisation();
        let solve = |end_only: bool| {
            let options = kpde::solve::SolveOptions {
                tableau: l.tableau.clone(),
                time_step: l.step,
                errors_at_end_only: end_only,
                threads: Some(2),
                ..Default::default()
            };
            kpde::solve::solve(&l.problem, &disc, &options).unwrap()
        };
        let (every, end) = (solve(false), solve(true));
        assert_eq!(every.state, end.state, "{name}");
        let (a, b) = (every.errors.unwrap(), end.errors.unwrap());
        assert!(a.linf_error_final > 0.0);
        for (what, x, y) in [
            ("linf_error_final", a.linf_error_final, b.linf_error_final),
            ("l2_error_final", a.l2_error_final, b.l2_error_final),
            (
                "linf_coef_error_final",
                a.linf_coef_error_final,
                b.linf_coef_error_final,
            ),
            ("l2_coef_error_final", a.l2_coef_error_final, b.l2_coef_error_final),
        ] {
            assert_eq!(x.to_bits(), y.to_bits(), "{name}: {what}");
        }
        // At t_end alone the maximum over time is the final error; tracked at every step it
        // is at least that.
        assert_eq!(b.linf_error, b.linf_error_final, "{name}");
        assert!(a.linf_error >= a.linf_error_final);
    }
}

#[test]
fn tol_chooses_the_reproducing_stencil_where_it_is_cheaper_and_reaches_the_tolerance() {
    // Periodic transport at 1e-7: the plain kernel's plan needs ≈ 3.5e4 points (5.5 s of loop
    // measured), the reproducing P = 6 at eps/h = 4 about 430 (0.03 s).
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().display().to_string();
    let (code, stdout, stderr) = kpde(&[
        "run",
        &problem("transport_periodic_1d.kpde"),
        "--tol",
        "1e-7",
        "--json",
        "--out",
        &out,
    ]);
    assert_eq!(code, 0, "{stderr}");
    let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let plan = &s["tolerance"];
    assert_eq!(plan["reproduce"], 6, "{plan}");
    assert_eq!(s["kernel"]["reproduce"], 6, "the run uses the chosen kernel");
    assert!((s["eps"].as_f64().unwrap() / s["h"].as_f64().unwrap() - 4.0).abs() < 1e-9);
    let achieved = s["linf_error_final"].as_f64().unwrap();
    assert!(achieved <= 3e-7, "achieved {achieved:e}");
    // Both kinds were piloted, and every pilot is listed.
    let kinds: std::collections::BTreeSet<u64> = plan["pilots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["reproduce"].as_u64().unwrap())
        .collect();
    assert_eq!(kinds, [0, 6].into_iter().collect(), "{plan}");

    // A file that sets its reproducing stencil is planned with its own P and eps/h.
    let (code, stdout, stderr) = kpde(&[
        "run",
        &problem("transport_periodic_1d.kpde"),
        "--set",
        "kernel.reproduce=8",
        "--eps",
        "5*2^-10",
        "--tol",
        "1e-8",
        "--json",
        "--out",
        &out,
    ]);
    assert_eq!(code, 0, "{stderr}");
    let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(s["tolerance"]["reproduce"], 8);
    assert!((s["eps"].as_f64().unwrap() / s["h"].as_f64().unwrap() - 5.0).abs() < 1e-9);
    assert!(
        s["linf_error_final"].as_f64().unwrap() <= 3e-8,
        "{}",
        s["linf_error_final"]
    );
}
