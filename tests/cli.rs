//! The real `kpde` binary, run in temporary directories: exit codes, messages and JSON.

use approx::assert_abs_diff_eq;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const KPDE: &str = env!("CARGO_BIN_EXE_kpde");

/// A small valid 1-D transport problem; bad cases are edits of it.
const GOOD: &str = r#"
title = "transport"
dim = 1

[pde]
f       = "a*rho_x"
initial = "bump(x)"
exact   = "bump(x - a*t)"

[params]
a = 0.5

[functions]
"bump(s)" = "max(0, 1 - (s/0.25)^2)^4"

[domain]
lower = [-1]
upper = [1]
t_end = 0.25

[kernel]
k = 2
order = 4

[discretisation]
h   = "2^-7"
eps = "2^-4"

[time]
cfl = 0.5
"#;

struct Run {
    code: i32,
    stdout: String,
    stderr: String,
}

fn run_in(dir: &Path, args: &[&str]) -> Run {
    run_env(dir, args, &[])
}

/// [`run_in`] with extra environment variables.
fn run_env(dir: &Path, args: &[&str], env: &[(&str, &Path)]) -> Run {
    let Output { status, stdout, stderr } = Command::new(KPDE)
        .args(args)
        .envs(env.iter().copied())
        .current_dir(dir)
        .output()
        .unwrap();
    Run {
        code: status.code().expect("kpde exited normally, not by a signal"),
        stdout: String::from_utf8_lossy(&stdout).into_owned(),
        stderr: String::from_utf8_lossy(&stderr).into_owned(),
    }
}

fn with_file(text: &str, args: &[&str]) -> (tempfile::TempDir, Run) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("p.kpde"), text).unwrap();
    let mut all = vec![args[0], "p.kpde"];
    all.extend_from_slice(&args[1..]);
    let r = run_in(dir.path(), &all);
    (dir, r)
}

fn edit(from: &str, to: &str) -> String {
    assert!(GOOD.contains(from), "the edit '{from}' does not apply");
    GOOD.replacen(from, to, 1)
}

#[test]
fn the_good_problem_runs_and_prints_one_json_object() {
    let (_d, r) = with_file(GOOD, &["run", "--json"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).expect("stdout is exactly one JSON object");
    for key in [
        "points",
        "steps",
        "dt",
        "wall_seconds",
        "t_end",
        "linf_error",
        "linf_coef_error",
        "linf_error_final",
        "l2_error_final",
    ] {
        assert!(v.get(key).is_some_and(|x| !x.is_null()), "missing {key} in {v}");
    }
    assert_eq!(v["points"], 257);
    assert_abs_diff_eq!(v["t_end"].as_f64().unwrap(), 0.25, epsilon = 1e-12);
    // A smooth bump transported by a 4th-order kernel at ε = 2⁻⁴: small but not zero.
    let e = v["linf_error"].as_f64().unwrap();
    assert!(e > 0.0 && e < 2e-2, "linf_error = {e}");
    assert!(r.stderr.is_empty(), "--json keeps stderr quiet: {}", r.stderr);
}

#[test]
fn options_replace_the_files_values() {
    let (_d, r) = with_file(
        GOOD,
        &[
            "run", "--json", "--h", "2^-6", "--eps", "2^-3", "--t-end", "0.125", "--dt", "1/64",
        ],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(v["points"], 129);
    assert_eq!(v["h"], 2f64.powi(-6));
    assert_eq!(v["eps"], 0.125);
    assert_eq!(v["steps"], 8);
    assert_eq!(v["dt"], 1.0 / 64.0);
    // Any other key through --set.
    let (_d, r) = with_file(
        GOOD,
        &["run", "--json", "--set", "kernel.order=6", "--set", "params.a=0.25"],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(v["kernel"]["order"], 6);
    assert_eq!(v["kernel"]["scales"].as_array().unwrap().len(), 3);
    let (_d, r) = with_file(GOOD, &["check", "--set", "params.a=0.25"]);
    assert!(r.stdout.contains("f             0.25*rho_x"), "{}", r.stdout);
}

#[test]
fn output_directory_gets_a_summary() {
    let (d, r) = with_file(GOOD, &["run", "--quiet", "--out", "res"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let text = std::fs::read_to_string(d.path().join("res/summary.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["points"], 257);
    assert!(r.stderr.is_empty(), "--quiet: {}", r.stderr);
    assert!(r.stdout.contains("linf_error"), "{}", r.stdout);
}

#[test]
fn check_shows_the_derived_information() {
    let (_d, r) = with_file(GOOD, &["check"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    for want in [
        "dimension     1",
        "257 points",
        "m = 7 (eps/h = 8.000), 15 taps",
        "f             0.5*rho_x",
        "f reads       rho_x",
        "[rho] no (only at each step's start, for the error, guards or snapshots), dx[rho] yes  (1 of 2 needed)",
        "df/drho       0",
        "df/drho_x     0.5",
        "stable step",
        "memory",
    ] {
        assert!(r.stdout.contains(want), "missing '{want}' in\n{}", r.stdout);
    }
}

#[test]
fn help_shows_worked_examples() {
    let dir = tempfile::tempdir().unwrap();
    for args in [vec!["--help"], vec!["run", "--help"], vec!["check", "--help"]] {
        let r = run_in(dir.path(), &args);
        assert_eq!(r.code, 0);
        assert!(r.stdout.contains("Example"), "{args:?}: {}", r.stdout);
        assert!(r.stdout.contains("kpde "), "{}", r.stdout);
    }
}

#[test]
fn a_solve_that_produces_nan_exits_3_and_says_where() {
    // ln of a negative number once the bump is there: NaN in the first step.
    let text = edit(r#"f       = "a*rho_x""#, r#"f       = "ln(rho - 0.5)""#);
    let (_d, r) = with_file(&text, &["run", "--json"]);
    assert_eq!(r.code, 3, "{}\n{}", r.stdout, r.stderr);
    assert!(r.stdout.is_empty(), "no JSON for a failed run: {}", r.stdout);
    assert!(r.stderr.contains("t = ") && r.stderr.contains("x = "), "{}", r.stderr);
    assert!(r.stderr.contains("NaN"), "{}", r.stderr);
    assert!(!r.stderr.contains("panicked"));
}

/// (description, file text or None for the good file, extra args, texts the message must contain)
type Case = (&'static str, Option<String>, Vec<&'static str>, Vec<&'static str>);

fn bad_cases() -> Vec<Case> {
    vec![
        (
            "periodic axis not a whole number of cells",
            Some(
                edit("t_end = 0.25", "t_end = 0.25\nboundary = \"periodic\"").replace("upper = [1]", "upper = [1.001]"),
            ),
            vec![],
            vec![
                "domain.boundary",
                "axis 0 is periodic",
                "2.001",
                "256.128",
                "whole number of cells",
                "discretisation.h",
            ],
        ),
        (
            "periodic stencil wrapping onto itself",
            Some(edit("t_end = 0.25", "t_end = 0.25\nboundary = \"periodic\"")),
            vec!["--eps", "1.5"],
            vec![
                "domain.boundary",
                "N = 256",
                "2m + 1 = 383",
                "wrap onto itself",
                "2m + 1 ≤ N",
            ],
        ),
        (
            "boundary list of the wrong length",
            Some(edit(
                "t_end = 0.25",
                "t_end = 0.25\nboundary = [\"periodic\", \"zero\"]",
            )),
            vec![],
            vec!["domain.boundary", "has 2 entries", "expected 1"],
        ),
        (
            "unknown boundary word",
            Some(edit("t_end = 0.25", "t_end = 0.25\nboundary = [\"wrap\"]")),
            vec![],
            vec!["domain.boundary[0]", "\"wrap\"", "\"zero\" or \"periodic\""],
        ),
        (
            "unknown guard action",
            Some(format!("{GOOD}\n[checks]\nedge = \"loud\"\n")),
            vec![],
            vec!["checks.edge", "\"loud\"", "\"warn\", \"stop\" or \"off\""],
        ),
        (
            "unknown variable",
            Some(edit(r#""a*rho_x""#, r#""a*rho_x + q""#)),
            vec![],
            vec!["pde.f", "'q'", "a*rho_x + q", "rho_x"],
        ),
        (
            "wrong arity",
            Some(edit(r#""a*rho_x""#, r#""sin(rho, 2)*rho_x""#)),
            vec![],
            vec!["pde.f", "'sin'", "1 argument", "given 2"],
        ),
        (
            "recursive helper",
            Some(edit(
                r#""bump(s)" = "max(0, 1 - (s/0.25)^2)^4""#,
                r#""loop(s)" = "bump(s)"
"bump(s)" = "loop(s) + max(0, 1 - (s/0.25)^2)^4""#,
            )),
            vec![],
            vec!["functions.", "themselves", "loop → bump → loop"],
        ),
        (
            "rho_y in 1-D",
            Some(edit(r#""a*rho_x""#, r#""a*rho_x + rho_y""#)),
            vec![],
            vec!["pde.f", "'rho_y'", "dim = 1", "rho_x"],
        ),
        (
            "malformed TOML",
            Some(edit("[domain]", "[domain")),
            vec![],
            vec!["line", "[domain"],
        ),
        (
            "unknown key",
            Some(edit("dim = 1", "dim = 1\nspeed = 3")),
            vec![],
            vec!["speed", "expected one of"],
        ),
        (
            "missing f",
            Some(edit(r#"f       = "a*rho_x""#, "")),
            vec![],
            vec!["missing field `f`"],
        ),
        (
            "non-numeric h",
            Some(edit(r#"h   = "2^-7""#, "h   = true")),
            vec![],
            vec!["h   = true", "a number or a constant expression"],
        ),
        (
            "h is an unknown name",
            Some(edit(r#"h   = "2^-7""#, r#"h   = "small""#)),
            vec![],
            vec!["discretisation.h", "small"],
        ),
        (
            "rho in the initial data",
            Some(edit(r#"initial = "bump(x)""#, r#"initial = "bump(x) + rho""#)),
            vec![],
            vec!["pde.initial", "'rho'", "the initial data"],
        ),
        (
            "t in the initial data",
            Some(edit(r#"initial = "bump(x)""#, r#"initial = "bump(x - t)""#)),
            vec![],
            vec!["pde.initial", "'t'"],
        ),
        (
            "unknown function",
            Some(edit(r#""a*rho_x""#, r#""a*rho_x + bmp(x)""#)),
            vec![],
            vec!["pde.f", "'bmp'", "bump"],
        ),
        (
            "unknown scheme",
            None,
            vec!["--scheme", "rk5"],
            vec!["--scheme", "rk5", "rk4, ssprk3, euler"],
        ),
        (
            "--dt with --cfl",
            None,
            vec!["--dt", "0.01", "--cfl", "0.5"],
            vec!["--dt", "--cfl"],
        ),
        (
            "lower of the wrong length",
            Some(edit("lower = [-1]", "lower = [-1, -1]")),
            vec![],
            vec!["domain.lower", "2 entries", "expected 1"],
        ),
        (
            "lower above upper",
            Some(edit("upper = [1]", "upper = [-2]")),
            vec![],
            vec!["domain", "lower[0] = -1", "upper[0] = -2"],
        ),
        (
            "negative h option",
            None,
            vec!["--h", "-2^-7"],
            vec!["--h", "-2^-7", "positive"],
        ),
        (
            "zero eps",
            Some(edit(r#"eps = "2^-4""#, "eps = 0")),
            vec![],
            vec!["discretisation.eps", "eps = 0", "positive"],
        ),
        (
            "odd kernel order",
            Some(edit("order = 4", "order = 3")),
            vec![],
            vec!["kernel.order", "order = 3", "even"],
        ),
        ("empty file", Some(String::new()), vec![], vec!["p.kpde", "empty"]),
        (
            "helper using a problem variable",
            Some(edit(
                r#""max(0, 1 - (s/0.25)^2)^4""#,
                r#""max(0, 1 - (s/0.25)^2)^4 + x""#,
            )),
            vec![],
            vec!["bump(s)", "'x'", "argument"],
        ),
        (
            "diff by a non-variable",
            Some(edit(r#""a*rho_x""#, r#""diff(rho^2, 2*rho)""#)),
            vec![],
            vec!["pde.f", "diff", "2*rho"],
        ),
        (
            "option that is not a number",
            None,
            vec!["--eps", "abc"],
            vec!["--eps", "abc"],
        ),
        ("unknown option", None, vec!["--speed", "3"], vec!["--speed"]),
        (
            "dim = 0",
            Some(edit("dim = 1", "dim = 0")),
            vec![],
            vec!["dim", "dim = 0", "1 to"],
        ),
        (
            "dt and cfl both in the file",
            Some(edit("cfl = 0.5", "cfl = 0.5\ndt = 0.01")),
            vec![],
            vec!["time", "both dt and cfl"],
        ),
        (
            "scales not distinct",
            Some(edit("order = 4", "order = 4\nscales = [1.0, 1.0]")),
            vec![],
            vec!["kernel.scales"],
        ),
        (
            "helper signature without parentheses",
            Some(edit(r#""bump(s)" = "#, "\"bump\" = \"1\"\n\"bump2(s)\" = ")),
            vec![],
            vec!["functions.\"bump\"", "name(arg1"],
        ),
        ("threads 0", None, vec!["--threads", "0"], vec!["--threads"]),
        (
            "t_end zero",
            Some(edit("t_end = 0.25", "t_end = 0")),
            vec![],
            vec!["domain.t_end", "positive"],
        ),
        (
            "negative --t-end",
            None,
            vec!["--t-end", "-1"],
            vec!["--t-end", "positive"],
        ),
        (
            "lower as a string",
            Some(edit("lower = [-1]", "lower = \"-1\"")),
            vec![],
            vec!["lower", "expected"],
        ),
        (
            "h as an array",
            Some(edit(r#"h   = "2^-7""#, "h   = [0.1]")),
            vec![],
            vec!["h   = [0.1]", "a number"],
        ),
        (
            "dim too large",
            Some(edit("dim = 1", "dim = 9")),
            vec![],
            vec!["dim", "dim = 9", "1 to 8"],
        ),
        (
            "unknown kernel family",
            Some(edit("k = 2", "k = 2\nbase = \"gauss\"")),
            vec![],
            vec!["kernel.base", "gauss", "wendland"],
        ),
        (
            "kernel k too large",
            Some(edit("k = 2", "k = 13")),
            vec![],
            vec!["kernel.k", "k = 13"],
        ),
        (
            "output.every zero",
            Some(edit("cfl = 0.5", "cfl = 0.5\n[output]\nevery = 0")),
            vec![],
            vec!["output.every", "positive"],
        ),
        (
            "max_growth not above 1",
            Some(edit("cfl = 0.5", "cfl = 0.5\nmax_growth = 1")),
            vec![],
            vec!["time.max_growth", "above 1"],
        ),
        ("--cfl zero", None, vec!["--cfl", "0"], vec!["--cfl", "positive"]),
        ("--dt negative", None, vec!["--dt", "-0.01"], vec!["--dt", "positive"]),
        (
            "--max-memory zero",
            None,
            vec!["--max-memory", "0"],
            vec!["--max-memory", "positive"],
        ),
        (
            "unknown engine",
            None,
            vec!["--engine", "gpu"],
            vec!["--engine gpu", "direct, fft or auto"],
        ),
        (
            "helper body not a string",
            Some(edit(r#""bump(s)" = "max(0, 1 - (s/0.25)^2)^4""#, r#""bump(s)" = 3"#)),
            vec![],
            vec!["functions.\"bump(s)\"", "string"],
        ),
        (
            "param clashing with a variable",
            Some(edit("a = 0.5", "a = 0.5\nx = 2")),
            vec![],
            vec!["params.x", "problem variable"],
        ),
        (
            "eps not above h",
            None,
            vec!["--eps", "2^-7"],
            vec!["--eps", "not above h"],
        ),
        (
            "unknown rtol for a fixed-step scheme",
            Some(edit("cfl = 0.5", "cfl = 0.5\nrtol = 1e-6")),
            vec![],
            vec!["time", "rtol", "bs32"],
        ),
        (
            "--set of an unknown key",
            None,
            vec!["--set", "kernel.ordr=6"],
            vec!["--set kernel.ordr=6", "ordr", "expected one of"],
        ),
        (
            "--set without a value",
            None,
            vec!["--set", "kernel.order"],
            vec!["--set kernel.order", "KEY=VALUE"],
        ),
        (
            "--set of a bad expression",
            None,
            vec!["--set", "pde.f=rho_x + w"],
            vec!["pde.f", "'w'"],
        ),
        (
            "param that is not a number",
            Some(edit("a = 0.5", "a = [1, 2]")),
            vec![],
            vec!["params.a", "a = [1, 2]", "a number"],
        ),
    ]
}

#[test]
fn bad_inputs_exit_2_with_one_clear_message() {
    let cases = bad_cases();
    assert!(cases.len() >= 15);
    let mut failures = Vec::new();
    for (what, text, args, wants) in &cases {
        let text = text.clone().unwrap_or_else(|| GOOD.to_string());
        for cmd in ["run", "check"] {
            let mut all = vec![cmd];
            all.extend(args.iter().copied());
            let (_d, r) = with_file(&text, &all);
            let ok_code = r.code == 2;
            let missing: Vec<&&str> = wants.iter().filter(|w| !r.stderr.contains(**w)).collect();
            let panicked = r.stderr.contains("panicked");
            let one_paragraph = !r.stderr.trim().contains("\n\n");
            if !ok_code || !missing.is_empty() || panicked || !r.stdout.is_empty() || !one_paragraph {
                failures.push(format!(
                    "{what} ({cmd}): exit {} (want 2), missing {missing:?}, stdout {:?}\nstderr: {}",
                    r.code, r.stdout, r.stderr
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

#[test]
fn non_finite_initial_data_or_exact_solution_is_bad_input_with_the_point() {
    let text = edit(r#"initial = "bump(x)""#, r#"initial = "sqrt(x)""#);
    for cmd in ["run", "check"] {
        let (_d, r) = with_file(&text, &[cmd]);
        assert_eq!(r.code, 2, "{cmd}: {}", r.stderr);
        assert!(r.stderr.contains("initial data is NaN at x = [-1.0]"), "{}", r.stderr);
    }
    // The exact solution is only evaluated while solving.
    let text = edit(r#"exact   = "bump(x - a*t)""#, r#"exact   = "ln(t - 0.1)""#);
    let (_d, r) = with_file(&text, &["run", "--dt", "0.05", "--json"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("exact solution is NaN at t = 0.05"), "{}", r.stderr);
    assert!(r.stdout.is_empty());
    // NaN at three points in the middle of the grid, finite after them: the first NaN is
    // reported (the error scan once let the next point's finite error replace it, and the
    // run then ended with exit 0 and an l2 error of NaN).
    let text = edit(
        r#"exact   = "bump(x - a*t)""#,
        r#"exact   = "bump(x - a*t) + 1e-30*sqrt(x^2 - 0.0001)""#,
    );
    let (_d, r) = with_file(&text, &["run", "--json"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("exact solution is NaN at t = "), "{}", r.stderr);
    assert!(r.stderr.contains("x = [-0.0078125]"), "{}", r.stderr);
}

#[test]
fn a_step_far_above_the_limit_exits_3_and_writes_no_nan() {
    // The issue's example: dt = 0.03 for series A at ε = 2⁻⁷ (the stable step is 8.5e-4).
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string("problems/burgers.kpde").unwrap();
    std::fs::write(dir.path().join("burgers.kpde"), text).unwrap();
    let r = run_in(dir.path(), &["run", "burgers.kpde", "--dt", "0.03"]);
    assert_eq!(r.code, 3, "{}", r.stderr);
    for want in [
        "blew up",
        "t = ",
        "x = [",
        "dt = 3.0000e-2",
        "stable step is 8.53",
        "reduce dt",
    ] {
        assert!(r.stderr.contains(want), "missing '{want}': {}", r.stderr);
    }
    assert!(
        r.stderr.contains("warning") && r.stderr.contains("× the estimated stable step"),
        "{}",
        r.stderr
    );
    let out = dir.path().join("out/burgers");
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(v["status"], "failed");
    let last = std::fs::read_to_string(out.join("last_finite.csv")).unwrap();
    assert_eq!(last.lines().count(), 8194, "header + one line per point");
    for text in [&summary, &last] {
        assert!(
            !text.to_lowercase().contains("nan") && !text.contains("inf"),
            "non-finite value written"
        );
    }
}

#[test]
fn every_problem_file_checks_and_has_a_finite_stable_step() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<_> = std::fs::read_dir(dir.join("problems"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "kpde"))
        .collect();
    files.sort();
    assert!(files.len() >= 9, "{files:?}");
    for f in files {
        let r = run_in(dir, &["check", f.to_str().unwrap()]);
        assert_eq!(r.code, 0, "{}: {}", f.display(), r.stderr);
        assert!(r.stdout.contains("stable step   "), "{}: {}", f.display(), r.stdout);
        assert!(
            !r.stdout.contains("warning"),
            "{}: defaults should not warn: {}",
            f.display(),
            r.stdout
        );
    }
}

/// Every problem file with its own defaults (about a minute in all):
/// `cargo test --release --test cli -- --ignored every_problem_file_runs`
#[test]
#[ignore]
fn every_problem_file_runs_with_its_defaults() {
    let dir = tempfile::tempdir().unwrap();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for e in std::fs::read_dir(root.join("problems")).unwrap() {
        let f = e.unwrap().path();
        let r = run_in(dir.path(), &["run", f.to_str().unwrap(), "--json"]);
        assert_eq!(r.code, 0, "{}: {}", f.display(), r.stderr);
        let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
        println!(
            "{}: {} steps, linf_error {}, {} s",
            f.display(),
            v["steps"],
            v["linf_error"],
            v["wall_seconds"]
        );
    }
}

#[test]
fn bench_writes_the_work_precision_csv_and_plot() {
    let (d, r) = with_file(GOOD, &["bench", "--h", "2^-6,2^-7", "--eps", "2^-3,2^-4", "--out", "b"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let csv = std::fs::read_to_string(d.path().join("b/bench.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 3, "{csv}");
    assert!(lines[0].starts_with("h,eps,points,taps,steps"));
    // Finer (h, eps): smaller error.
    let err = |l: &str| l.split(',').nth(9).unwrap().parse::<f64>().unwrap();
    assert!(err(lines[2]) < err(lines[1]), "{csv}");
    let png = std::fs::read(d.path().join("b/bench.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let (_d, r) = with_file(GOOD, &["bench", "--h", "2^-6,2^-7", "--eps", "2^-3"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("paired"), "{}", r.stderr);
}

#[test]
fn kernels_prints_the_moments_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let r = run_in(
        dir.path(),
        &["kernels", "--dim", "1", "--k", "2", "--order", "4", "--plot", "k.png"],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stdout.contains("p(r)          1·r^0 + 5·r^1 + 8·r^2"), "{}", r.stdout);
    assert!(r.stdout.contains("weights [-1.77777"), "{}", r.stdout);
    // ∫ζ = 1, moments 1–3 vanish, the 4th does not.
    let line = r.stdout.lines().find(|l| l.starts_with("moments")).unwrap();
    let vals: Vec<f64> = line
        .split(": ")
        .nth(1)
        .unwrap()
        .split("   ")
        .next()
        .unwrap()
        .split(", ")
        .map(|v| v.trim().parse().unwrap())
        .collect();
    assert_eq!(vals.len(), 5);
    assert!(
        (vals[0] - 1.0).abs() < 1e-9 && vals[1..4].iter().all(|v| v.abs() < 1e-9),
        "{vals:?}"
    );
    assert!(vals[4].abs() > 1e-4, "{vals:?}");
    assert_eq!(&std::fs::read(dir.path().join("k.png")).unwrap()[1..4], b"PNG");
    let r = run_in(dir.path(), &["kernels", "--order", "5"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
}

#[test]
fn new_writes_a_template_that_runs() {
    let dir = tempfile::tempdir().unwrap();
    for dim in ["1", "2", "3"] {
        let name = format!("t{dim}");
        let r = run_in(dir.path(), &["new", &name, "--dim", dim]);
        assert_eq!(r.code, 0, "{}", r.stderr);
        let r = run_in(dir.path(), &["run", &format!("{name}.kpde"), "--json"]);
        assert_eq!(r.code, 0, "{}", r.stderr);
        let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
        // Coarse on purpose (it runs in seconds): ε is a quarter of the bump's radius in 3-D.
        let limit = if dim == "3" { 0.15 } else { 0.05 };
        assert!(v["linf_error"].as_f64().unwrap() < limit, "{dim}-D template: {v}");
        assert!(r.stderr.is_empty() || !r.stderr.contains("warning"), "{}", r.stderr);
    }
    let r = run_in(dir.path(), &["new", "t1"]);
    assert_eq!(r.code, 2, "an existing file is not overwritten without --force");
}

#[test]
fn sigint_stops_with_a_checkpoint_and_resume_ends_bitwise_like_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string("problems/burgers.kpde").unwrap();
    std::fs::write(dir.path().join("burgers.kpde"), text).unwrap();
    let r = run_in(
        dir.path(),
        &["run", "burgers.kpde", "--out", "full", "--quiet", "--threads", "2"],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    // The same run, interrupted once its second snapshot (t = 0.1) exists.
    let child = Command::new(KPDE)
        .args(["run", "burgers.kpde", "--out", "part", "--quiet", "--threads", "2"])
        .current_dir(dir.path())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while !dir.path().join("part/snapshot_0001.csv").exists() && start.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // SAFETY: sending a signal to our own child process.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGINT);
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("interrupted at t = ") && stderr.contains("kpde run --resume part"),
        "{stderr}"
    );
    assert!(dir.path().join("part/checkpoint/state.bin").is_file());
    assert!(
        !dir.path().join("part/summary.json").exists(),
        "no summary before the run ends"
    );

    let r = run_in(dir.path(), &["run", "--resume", "part", "--quiet"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let full = std::fs::read(dir.path().join("full/state.bin")).unwrap();
    let part = std::fs::read(dir.path().join("part/state.bin")).unwrap();
    assert_eq!(full.len(), 8 * 8193);
    assert!(
        full == part,
        "the resumed final state differs from the uninterrupted one"
    );
    let read = |p: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.path().join(p)).unwrap()).unwrap()
    };
    let (a, b) = (read("full/summary.json"), read("part/summary.json"));
    for (k, v) in a.as_object().unwrap() {
        // Figures of the process rather than of the result: the times (the guards' share
        // too), and the share of instructions folding skipped (the resumed process counts
        // only its own part).
        if ["wall_seconds", "fold_skipped", "total_seconds", "guard_seconds"].contains(&k.as_str()) {
            continue;
        }
        if k == "error_estimate" {
            // Its companions are solved afresh by the resumed process: the same figures,
            // other seconds.
            for f in ["value", "vouched", "observed_exponent", "note"] {
                assert_eq!(v.get(f), b[k].get(f), "error_estimate.{f} differs");
            }
            continue;
        }
        assert_eq!(Some(v), b.get(k), "summary field {k} differs");
    }
    assert_eq!(b["resumed"], true);
    assert!(
        !dir.path().join("part/checkpoint").exists(),
        "the checkpoint is removed once used"
    );
    let r = run_in(dir.path(), &["run", "--resume", "part"]);
    assert_eq!(r.code, 2, "nothing left to resume: {}", r.stderr);
}

#[test]
fn files_that_cannot_be_read() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("adir")).unwrap();
    std::fs::write(dir.path().join("bin.kpde"), [0x64, 0x69, 0x6d, 0xff, 0xfe, 0x0a]).unwrap();
    for (file, want) in [
        ("missing.kpde", "cannot read"),
        ("adir", "directory"),
        ("bin.kpde", "UTF-8"),
    ] {
        let r = run_in(dir.path(), &["run", file]);
        assert_eq!(r.code, 2, "{file}: {}", r.stderr);
        assert!(
            r.stderr.contains(file) && r.stderr.contains(want),
            "{file}: {}",
            r.stderr
        );
    }
}

#[test]
fn an_unwritable_output_directory_is_refused_before_solving() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("p.kpde"), GOOD).unwrap();
    // A file where the directory should be: create_dir_all fails even as root.
    std::fs::write(dir.path().join("blocker"), "").unwrap();
    let r = run_in(dir.path(), &["run", "p.kpde", "--out", "blocker/res"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("blocker/res") && r.stderr.contains("not writable"),
        "{}",
        r.stderr
    );
    let _ = PathBuf::new();
}

/// `kpde run FILE ARGS --quiet --json --out on` and the same with `flag` and `--out off`
/// (in `dir`): the printed summaries and the final states (state.bin), in that order.
fn on_and_off(dir: &Path, file: &str, args: &[&str], flag: &str) -> Vec<(serde_json::Value, Vec<u8>)> {
    [("on", None), ("off", Some(flag))]
        .into_iter()
        .map(|(out, extra)| {
            let mut all = vec!["run", file];
            all.extend_from_slice(args);
            all.extend(["--quiet", "--json", "--out", out]);
            all.extend(extra);
            let r = run_in(dir, &all);
            assert_eq!(r.code, 0, "{}", r.stderr);
            let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
            (v, std::fs::read(dir.join(out).join("state.bin")).unwrap())
        })
        .collect()
}

#[test]
fn hoisting_sub_expressions_of_x_changes_no_bit() {
    // The pendulum's f has sin(x) and other parts of the coordinates alone: `check` reports
    // them hoisted, and the run with them precomputed ends bitwise like the run without.
    let dir = tempfile::tempdir().unwrap();
    let file = std::fs::canonicalize("problems/lyapunov_pendulum_2d.kpde").unwrap();
    let file = file.to_str().unwrap();
    let r = run_in(dir.path(), &["check", file]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stdout.contains("hoisted       5 sub-expression(s)"), "{}", r.stdout);
    let runs = on_and_off(dir.path(), file, &["--t-end", "1"], "--no-hoist");
    assert_eq!(
        (&runs[0].0["hoist"], &runs[1].0["hoist"]),
        (&true.into(), &false.into())
    );
    assert!(
        !runs[0].1.is_empty() && runs[0].1 == runs[1].1,
        "hoisting changed the result"
    );
}

#[test]
fn folding_skips_the_bump_outside_its_support_and_changes_no_bit() {
    // Series A's source term and exact solution vanish where |x + t| ≥ 1/2, about half the
    // box at every step: folding must skip a large share of their instructions, and the
    // run must end bitwise like the run with --no-fold (state and every error figure).
    // The bump's shape gets a factor cosh(min(r, 0)) = 1 (r ≥ 0): the same values, but
    // library calls, without which native code runs every block whole (not analysed).
    let dir = tempfile::tempdir().unwrap();
    let file = std::fs::canonicalize("problems/burgers.kpde").unwrap();
    let file = file.to_str().unwrap();
    let shape = r#"functions."phi(r)"="9/16 * max(0, 1 - r)^6 * (35*r^2 + 18*r + 3) * cosh(min(r, 0))""#;
    let runs = on_and_off(dir.path(), file, &["--t-end", "0.25", "--set", shape], "--no-fold");
    let (on, off) = (&runs[0], &runs[1]);
    assert_eq!((&on.0["fold"], &off.0["fold"]), (&true.into(), &false.into()));
    assert!(!on.1.is_empty() && on.1 == off.1, "folding changed the result");
    for k in [
        "linf_error",
        "linf_coef_error",
        "linf_error_final",
        "l2_error_final",
        "steps",
    ] {
        assert_eq!(on.0[k], off.0[k], "{k}");
    }
    let f = on.0["fold_skipped"]["f"].as_f64().unwrap();
    let exact = on.0["fold_skipped"]["exact"].as_f64().unwrap();
    // Measured 0.59 and 0.52 (8193 points, 32 blocks); the bump's support is half the box.
    assert!(f > 0.4 && exact > 0.4, "skipped f {f}, exact {exact}");
    assert!(off.0.get("fold_skipped").is_none(), "{}", off.0);
}

#[test]
fn calibrate_writes_the_ratio_that_check_and_the_automatic_choice_then_use() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let file = std::fs::canonicalize("problems/burgers.kpde").unwrap();
    let file = file.to_str().unwrap();
    let kpde = |args: &[&str]| run_env(dir.path(), args, &[("KPDE_CACHE_DIR", &cache)]);
    let engine_of_run = |extra: &[&str]| -> String {
        let mut args = vec!["run", file, "--t-end", "0.002", "--json", "--quiet"];
        args.extend_from_slice(extra);
        let r = kpde(&args);
        assert_eq!(r.code, 0, "{}", r.stderr);
        let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
        v["engine"].as_str().unwrap().to_string()
    };
    let path = cache.join("calibration.json");

    // No file: the built-in ratio; series A (m = 31) uses the direct engine.
    let r = kpde(&["check", file]);
    assert!(
        r.stdout.contains("engine        auto → direct") && r.stdout.contains("built in;"),
        "{}",
        r.stdout
    );

    // --dry-run measures without writing; calibrate writes a plausible ratio.
    let r = kpde(&["calibrate", "--dry-run"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(
        r.stdout.contains("direct/FFT cost ratio") && !path.exists(),
        "{}",
        r.stdout
    );
    let r = kpde(&["calibrate"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let ratio = v["direct_over_fft"].as_f64().unwrap();
    assert!(ratio.is_finite() && ratio > 1e-3 && ratio < 1e3, "{ratio}");
    assert_eq!(v["measurements"].as_array().unwrap().len(), 2);
    let r = kpde(&["check", file]);
    assert!(
        r.stdout.contains(&format!("calibrated, {}", path.display())),
        "{}",
        r.stdout
    );

    // A machine whose direct multiply-adds cost 100 FFT operations: the automatic choice
    // moves to the FFT, in check and in the run; an explicit engine is kept.
    std::fs::write(&path, r#"{"direct_over_fft": 100}"#).unwrap();
    let r = kpde(&["check", file]);
    assert!(
        r.stdout
            .contains("engine        auto → fft (direct/FFT cost ratio 100.000"),
        "{}",
        r.stdout
    );
    assert_eq!(engine_of_run(&[]), "fft");
    assert_eq!(engine_of_run(&["--engine", "direct"]), "direct");

    // A broken file is named, ignored, and the built-in ratio used.
    std::fs::write(&path, "{ not json").unwrap();
    let r = kpde(&["check", file]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(
        r.stdout.contains("auto → direct") && r.stdout.contains("ignored (expected a JSON object"),
        "{}",
        r.stdout
    );
    assert_eq!(engine_of_run(&[]), "direct");
}

#[test]
fn a_sweep_run_again_reuses_its_finished_entries() {
    // `kpde sweep` keeps each finished entry in its output directory (entries/); the same
    // sweep run again reads them back instead of solving, and gives the same tables. A
    // different input (here a --set value) solves again.
    let dir = tempfile::tempdir().unwrap();
    let file = std::fs::canonicalize("problems/burgers.kpde").unwrap();
    let file = file.to_str().unwrap();
    let out = dir.path().join("sw");
    let out_s = out.to_str().unwrap();
    let sweep = |extra: &[&str]| {
        let mut args = vec![
            "sweep",
            file,
            "--h",
            "2^-9:2^-10",
            "--eps",
            "2^-6",
            "--set",
            "domain.t_end=0.1",
            "--out",
            out_s,
        ];
        args.extend_from_slice(extra);
        let r = run_in(dir.path(), &args);
        assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
        r
    };
    let first = sweep(&[]);
    assert!(!first.stderr.contains("kept from an earlier run"), "{}", first.stderr);
    let kept: Vec<_> = std::fs::read_dir(out.join("entries")).unwrap().collect();
    assert_eq!(kept.len(), 2, "one file per entry");
    let table = std::fs::read_to_string(out.join("table.csv")).unwrap();
    let second = sweep(&[]);
    assert_eq!(
        second.stderr.matches("kept from an earlier run").count(),
        2,
        "{}",
        second.stderr
    );
    assert_eq!(std::fs::read_to_string(out.join("table.csv")).unwrap(), table);
    let third = sweep(&["--set", "params.delta=0.45"]);
    assert!(!third.stderr.contains("kept from an earlier run"), "{}", third.stderr);
    assert_ne!(std::fs::read_to_string(out.join("table.csv")).unwrap(), table);
}
