//! The validity guards through the real binary: they fire where the method's assumptions
//! fail (a solution carried out of its box, a Burgers shock forming), stop the run with
//! `--strict`, and stay silent on every smooth, well-posed file shipped in `problems/`.

use std::path::Path;
use std::process::Command;

const KPDE: &str = env!("CARGO_BIN_EXE_kpde");

struct Out {
    code: i32,
    stderr: String,
    summary: serde_json::Value,
}

fn kpde(dir: &Path, args: &[&str]) -> Out {
    let o = Command::new(KPDE).current_dir(dir).args(args).output().unwrap();
    let summary = std::fs::read_to_string(dir.join("out/summary.json"))
        .map(|t| serde_json::from_str(&t).unwrap())
        .unwrap_or(serde_json::Value::Null);
    Out {
        code: o.status.code().unwrap_or(-1),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
        summary,
    }
}

fn warnings(s: &serde_json::Value) -> &Vec<serde_json::Value> {
    s["warnings"].as_array().expect("summary.json has a warnings list")
}

#[test]
fn the_drift_template_carried_out_of_its_box_warns_and_strict_stops() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    assert_eq!(kpde(d, &["new", "drift", "--dim", "1"]).code, 0);
    // Silent while the bump (radius 0.5, speed 0.5, from 0) stays inside [−1.5, 1.5].
    let quiet = kpde(d, &["run", "drift.kpde", "--out", "out", "--json"]);
    assert_eq!(quiet.code, 0, "{}", quiet.stderr);
    assert!(warnings(&quiet.summary).is_empty(), "{:?}", quiet.summary["warnings"]);
    assert!(!quiet.stderr.contains("warning"), "{}", quiet.stderr);
    // t_end = 4: its support meets the band within ε of the upper edge at t ≈ 1.94.
    let out = kpde(d, &["run", "drift.kpde", "--t-end", "4", "--out", "out", "--json"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let w = &warnings(&out.summary)[0];
    assert_eq!(w["kind"], "edge");
    let (t, x) = (w["t"].as_f64().unwrap(), w["x"][0].as_f64().unwrap());
    assert!((1.9..2.6).contains(&t), "t = {t}");
    assert!(x > 1.4, "x = {x}");
    assert!(
        out.stderr
            .contains("warning: the solution reached the upper end of axis 0"),
        "{}",
        out.stderr
    );
    assert!(out.stderr.contains(&format!("t = {t:.6}")), "{}", out.stderr);
    // Once per run.
    assert_eq!(out.stderr.matches("reached the upper end").count(), 1, "{}", out.stderr);
    // --strict: exit 3, status failed, the state when it fired kept.
    let strict = kpde(d, &["run", "drift.kpde", "--t-end", "4", "--out", "out", "--strict"]);
    assert_eq!(strict.code, 3, "{}", strict.stderr);
    assert_eq!(strict.summary["status"], "failed");
    assert_eq!(warnings(&strict.summary)[0]["kind"], "edge");
    assert_eq!(strict.summary["last_finite_t"].as_f64(), Some(t));
    assert!(d.join("out/last_finite.csv").exists());
    assert!(strict.stderr.contains("--strict"), "{}", strict.stderr);
    // [checks] edge = "off" silences it.
    let text =
        std::fs::read_to_string(d.join("drift.kpde")).unwrap() + "\n[checks]\nedge = \"off\"\nsmoothness = \"off\"\n";
    std::fs::write(d.join("off.kpde"), text).unwrap();
    let off = kpde(d, &["run", "off.kpde", "--t-end", "4", "--out", "out", "--json"]);
    assert_eq!(off.code, 0, "{}", off.stderr);
    assert!(warnings(&off.summary).is_empty());
}

#[test]
fn a_burgers_shock_fires_the_smoothness_guard_near_the_breaking_time() {
    let t_star = 1.0 / (24.0 * 0.05f64.sqrt() * 0.64);
    assert!((t_star - 0.2912).abs() < 1e-4);
    // examples/burgers_shock.kpde: ∂tρ + ρ ρ_x = 0 from the bump (1 − 4x²)₊³; −ρ₀′ is largest
    // at x² = 1/20, where it is 24·x·(4/5)² = 3.434, so the breaking time is t* = 0.2912.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/burgers_shock.kpde")).unwrap();
    std::fs::write(d.join("shock.kpde"), text).unwrap();
    for (h, eps) in [("2^-10", "2^-6"), ("2^-12", "2^-7")] {
        let out = kpde(
            d,
            &["run", "shock.kpde", "--h", h, "--eps", eps, "--out", "out", "--json"],
        );
        assert_eq!(out.code, 0, "{}", out.stderr);
        let ws = warnings(&out.summary);
        let w = ws
            .iter()
            .find(|w| w["kind"] == "smoothness")
            .expect("a smoothness warning");
        let t = w["t"].as_f64().unwrap();
        println!("h = {h}, eps = {eps}: fired at t = {t} = {:.2} t*", t / t_star);
        assert!((0.7 * t_star..=1.5 * t_star).contains(&t), "t = {t}, t* = {t_star}");
        assert!(
            out.stderr.contains("warning: the solution stopped being smooth"),
            "{}",
            out.stderr
        );
        // f = ρ ρ_x is affine in ∇ρ: no kink forms through the gradient, and the kink
        // indicator (off for such an f) does not speak for the shock of ρ.
        assert!(ws.iter().all(|w| w["kind"] != "kink"), "{ws:?}");
        // --strict stops at the first warning.
        let strict = kpde(
            d,
            &["run", "shock.kpde", "--h", h, "--eps", eps, "--out", "out", "--strict"],
        );
        assert_eq!(strict.code, 3, "{}", strict.stderr);
        assert_eq!(strict.summary["status"], "failed");
        assert_eq!(warnings(&strict.summary).last().unwrap()["kind"], "smoothness");
        assert_eq!(strict.summary["last_finite_t"].as_f64(), Some(t));
    }
    // Stopped well before the shock (t_end = 0.5 t*), the same problem is silent.
    let early = kpde(d, &["run", "shock.kpde", "--t-end", "0.145", "--out", "out", "--json"]);
    assert_eq!(early.code, 0);
    assert!(warnings(&early.summary).is_empty(), "{:?}", early.summary["warnings"]);
}

#[test]
fn the_kink_indicator_fires_near_the_kink_of_osher_and_shus_problem_and_not_at_half_its_time() {
    // ∂tφ + ½(φ_x + 1)² = 0, φ₀ = −cos πx on the circle [−1, 1): u = φ_x obeys
    // u_t + (u + 1)u_x = 0 with u₀ = π sin πx, so the characteristics first meet (∇φ jumps)
    // at t* = 1/max(−u₀′) = 1/π². problems/hj_osher_shu_1d.kpde stops at t*/2 (and checks
    // its error against the solution by characteristics); the example runs to 2 t*.
    let t_star = 1.0 / std::f64::consts::PI.powi(2);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let before = root.join("problems/hj_osher_shu_1d.kpde");
    let past = root.join("examples/hj_osher_shu_kink.kpde");
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cases: &[(&str, &str, &[&str])] = &[
        ("2^-9", "2^-5", &[]),
        ("2^-11", "2^-6", &[]),
        // A reproducing kernel (P = 6 at eps/h = 4), whose smoothness guard does not fire
        // past this kink at all.
        ("2^-9", "2^-7", &["--set", "kernel.reproduce=6"]),
    ];
    for &(h, eps, extra) in cases {
        let grid = [&["--h", h, "--eps", eps, "--out", "out", "--json"][..], extra].concat();
        let quiet = kpde(d, &[&["run", before.to_str().unwrap()][..], &grid].concat());
        assert_eq!(quiet.code, 0, "{}", quiet.stderr);
        assert!(
            warnings(&quiet.summary).is_empty(),
            "{h} {eps}: {:?}",
            quiet.summary["warnings"]
        );
        // The exact solution holds before the kink: the run is accurate there.
        let err = quiet.summary["linf_error_final"].as_f64().unwrap();
        assert!(err < 1e-4, "{h} {eps}: linf_error_final {err}");
        let out = kpde(d, &[&["run", past.to_str().unwrap()][..], &grid].concat());
        assert_eq!(out.code, 0, "{}", out.stderr);
        let w = warnings(&out.summary)
            .iter()
            .find(|w| w["kind"] == "kink")
            .unwrap_or_else(|| panic!("{h} {eps}: no kink warning: {:?}", out.summary["warnings"]));
        let t = w["t"].as_f64().unwrap();
        println!(
            "h = {h}, eps = {eps} {extra:?}: the kink indicator fired at t = {t:.6} = {:.3} t*",
            t / t_star
        );
        assert!((0.7 * t_star..=1.5 * t_star).contains(&t), "t = {t}, t* = {t_star}");
        // It is the first warning, and it names the time and the growth.
        assert_eq!(warnings(&out.summary)[0]["kind"], "kink");
        assert!(
            out.stderr
                .contains("warning: the gradient is steepening towards a kink"),
            "{}",
            out.stderr
        );
        assert!(out.stderr.contains(&format!("t = {t:.6}")), "{}", out.stderr);
        let x = w["x"][0].as_f64().unwrap();
        // Near ξ = ±1 carried by the speed 1 + u ≈ 1: x ≈ −1 + t on the circle.
        assert!((x - (-1.0 + t)).abs() < 0.1, "x = {x}");
    }
    let strict = kpde(d, &["run", past.to_str().unwrap(), "--out", "out", "--strict"]);
    assert_eq!(strict.code, 3, "{}", strict.stderr);
    assert_eq!(warnings(&strict.summary)[0]["kind"], "kink");
}

#[test]
fn every_problem_file_not_pinned_by_the_behaviour_test_runs_without_warnings() {
    // tests/behaviour.rs runs the files recorded in tests/data/behaviour.json at their
    // defaults with both engines and requires silence; every other file of problems/ is run
    // here. The list comes from the directory, so a file is covered the day it is added.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let recorded: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("tests/data/behaviour.json")).unwrap()).unwrap();
    let pinned: std::collections::BTreeSet<String> = recorded
        .as_object()
        .unwrap()
        .keys()
        .map(|k| k.split_once(' ').unwrap().0.to_string())
        .collect();
    let mut files: Vec<String> = std::fs::read_dir(root.join("problems"))
        .unwrap()
        .map(|e| format!("problems/{}", e.unwrap().file_name().to_string_lossy()))
        .filter(|f| f.ends_with(".kpde") && !pinned.contains(f))
        .collect();
    files.sort();
    // Today: the three periodic files (added after the recording).
    assert!(files.len() >= 3, "{files:?}");
    for f in &files {
        let dir = tempfile::tempdir().unwrap();
        let file = root.join(f);
        let out = kpde(dir.path(), &["run", file.to_str().unwrap(), "--out", "out", "--json"]);
        assert_eq!(out.code, 0, "{f}: {}", out.stderr);
        assert!(warnings(&out.summary).is_empty(), "{f}: {:?}", out.summary["warnings"]);
        assert!(!out.stderr.contains("warning"), "{f}: {}", out.stderr);
    }
}

#[test]
fn a_resumed_run_keeps_the_warnings_and_does_not_repeat_them() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    assert_eq!(kpde(d, &["new", "drift", "--dim", "1"]).code, 0);
    // A finer grid, so the run lasts long enough after the warning to be interrupted.
    let args = ["run", "drift.kpde", "--t-end", "4", "--h", "2^-13", "--json"];
    let full = kpde(d, &[&args[..], &["--out", "out"]].concat());
    assert_eq!(full.code, 0, "{}", full.stderr);
    let mut child = Command::new(KPDE)
        .current_dir(d)
        .args(args)
        .args(["--out", "part"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines();
    for line in lines.by_ref() {
        let line = line.unwrap();
        first.push_str(&line);
        first.push('\n');
        if line.starts_with("warning: the solution reached") {
            // SAFETY: sending a signal to our own child process.
            unsafe {
                libc::kill(child.id() as libc::pid_t, libc::SIGINT);
            }
            break;
        }
    }
    first.extend(lines.map(|l| l.unwrap() + "\n"));
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "interrupted after the warning: {first}");
    let resumed = Command::new(KPDE)
        .current_dir(d)
        .args(["run", "--resume", "part", "--json"])
        .output()
        .unwrap();
    let second = String::from_utf8_lossy(&resumed.stderr);
    assert!(resumed.status.success(), "{second}");
    assert!(
        !second.contains("reached the upper end"),
        "warned again on resume: {second}"
    );
    let part: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("part/summary.json")).unwrap()).unwrap();
    assert_eq!(
        part["warnings"], full.summary["warnings"],
        "the uninterrupted run's warnings"
    );
    assert_eq!(part["resumed"], true);
}

#[test]
fn the_guards_fire_and_stay_silent_alike_with_reproducing_kernels() {
    // The drift template, the Burgers shock and the periodic files again, with reproducing
    // stencils at eps/h = 4 (P = 4 and 6): the guards read [ρ] and ρ_i as before, so they must
    // keep their behaviour (measured: edge at t = 2.17 with P = 6, the plain kernel's band
    // being 4 times wider; the shock at 1.01–1.02 t*).
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    assert_eq!(kpde(d, &["new", "drift", "--dim", "1"]).code, 0);
    let h = "2^-7"; // the template's h (and eps = 4h, with reproduce = 6)
    let text = std::fs::read_to_string(d.join("drift.kpde")).unwrap();
    assert!(text.contains(&format!("\"{h}\"")), "{text}");
    let eps = format!("4*{h}");
    for p in ["4", "6"] {
        let set = format!("kernel.reproduce={p}");
        let run = |extra: &[&str]| {
            let base = [
                "run",
                "drift.kpde",
                "--eps",
                &eps,
                "--set",
                &set,
                "--out",
                "out",
                "--json",
            ];
            kpde(d, &[&base[..], extra].concat())
        };
        let quiet = run(&[]);
        assert_eq!(quiet.code, 0, "{}", quiet.stderr);
        assert_eq!(quiet.summary["kernel"]["reproduce"].as_u64(), Some(p.parse().unwrap()));
        assert!(
            warnings(&quiet.summary).is_empty(),
            "P {p}: {:?}",
            quiet.summary["warnings"]
        );
        let out = run(&["--t-end", "4"]);
        let w = &warnings(&out.summary)[0];
        assert_eq!(w["kind"], "edge", "P {p}");
        let t = w["t"].as_f64().unwrap();
        assert!((1.9..2.6).contains(&t), "P {p}: t = {t}");
    }
    let t_star = 1.0 / (24.0 * 0.05f64.sqrt() * 0.64);
    let shock = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/burgers_shock.kpde");
    let shock = shock.to_str().unwrap();
    for (h, eps, p) in [
        ("2^-10", "4*2^-10", "6"),
        ("2^-12", "4*2^-12", "4"),
        ("2^-9", "3*2^-9", "4"),
    ] {
        let set = format!("kernel.reproduce={p}");
        let out = kpde(
            d,
            &[
                "run", shock, "--h", h, "--eps", eps, "--set", &set, "--out", "out", "--json",
            ],
        );
        assert_eq!(out.code, 0, "{}", out.stderr);
        let w = warnings(&out.summary)
            .iter()
            .find(|w| w["kind"] == "smoothness")
            .unwrap_or_else(|| panic!("h {h} P {p}: no smoothness warning"));
        let t = w["t"].as_f64().unwrap();
        assert!(
            (0.7 * t_star..=1.5 * t_star).contains(&t),
            "h {h} P {p}: t = {t}, t* = {t_star}"
        );
        let early = kpde(
            d,
            &[
                "run", shock, "--h", h, "--eps", eps, "--set", &set, "--t-end", "0.145", "--out", "out", "--json",
            ],
        );
        assert!(
            warnings(&early.summary).is_empty(),
            "h {h} P {p}: {:?}",
            early.summary["warnings"]
        );
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for (f, eps, p) in [
        ("transport_periodic_1d", "4*2^-10", "6"),
        ("transport_periodic_2d", "3*2^-7", "5"),
        ("burgers_periodic_1d", "4*2^-11", "6"),
    ] {
        let file = root.join(format!("problems/{f}.kpde"));
        let set = format!("kernel.reproduce={p}");
        let out = kpde(
            d,
            &[
                "run",
                file.to_str().unwrap(),
                "--eps",
                eps,
                "--set",
                &set,
                "--out",
                "out",
                "--json",
            ],
        );
        assert_eq!(out.code, 0, "{f}: {}", out.stderr);
        assert!(
            warnings(&out.summary).is_empty(),
            "{f} P {p}: {:?}",
            out.summary["warnings"]
        );
    }
}

#[test]
fn the_initial_check_fires_at_t_0_where_the_kernel_does_not_reconstruct_the_data() {
    // Issue 44's silent cases: data that does not vanish at a zero edge (a periodic profile
    // on a zero box, a bump on a constant background: the edge guard at t = 0) and a kernel
    // finer than the grid (the initial check; the
    // order-8 combination, smallest scale 0.4 ε, at eps/h = 4). Each must warn at t = 0 with
    // the point and the figure, and stop with --strict; the files of problems/ stay silent
    // (tests/behaviour.rs and the directory test above).
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let file = |name: &str, initial: &str, exact: &str, lower: f64, upper: f64| {
        let text = format!(
            "dim = 1\n[pde]\nf = \"rho_x\"\ninitial = \"{initial}\"\nexact = \"{exact}\"\n[domain]\nlower = [{lower}]\n\
             upper = [{upper}]\nt_end = 0.5\n[discretisation]\nh = \"2^-8\"\neps = \"2^-4\"\n"
        );
        std::fs::write(d.join(name), text).unwrap();
    };
    file("periodic.kpde", "2 + cos(2*pi*x)", "2 + cos(2*pi*(x - t))", 0.0, 1.0);
    file(
        "background.kpde",
        "0.5 + exp(-40*x^2)",
        "0.5 + exp(-40*(x - t)^2)",
        -1.0,
        1.0,
    );
    for (name, x0, low) in [("periodic.kpde", 0.0, 0.3), ("background.kpde", -1.0, 0.1)] {
        let out = kpde(d, &["run", name, "--out", "out", "--json"]);
        assert_eq!(out.code, 0, "{}", out.stderr);
        // At a zero edge the edge guard says it, before the first step and by its absolute
        // threshold (S₀, which the edge inflates, does not scale it then); the initial
        // check's warning for the same point is left out.
        let ws = warnings(&out.summary);
        assert_eq!(ws.len(), 1, "{name}: {ws:?}");
        let w = &ws[0];
        assert_eq!(w["kind"], "edge", "{name}: {w}");
        assert_eq!(w["t"].as_f64(), Some(0.0));
        assert!((w["x"][0].as_f64().unwrap() - x0).abs() < 0.05, "{name}: {w}");
        let s0 = out.summary["initial_reconstruction_error"].as_f64().unwrap();
        assert!(s0 > low, "{name}: S0 = {s0}");
        let m = w["message"].as_str().unwrap();
        assert!(
            m.contains("the initial data is") && m.contains("the lower end of axis 0"),
            "{m}"
        );
        assert!(out.stderr.contains("warning: the initial data is"), "{}", out.stderr);
        let strict = kpde(d, &["run", name, "--out", "out", "--strict"]);
        assert_eq!(strict.code, 3, "{}", strict.stderr);
        // kpde check computes the same figure without solving, and warns of it.
        let o = Command::new(KPDE)
            .current_dir(d)
            .args(["check", name])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&o.stdout);
        let line = text
            .lines()
            .find(|l| l.starts_with("initial data"))
            .unwrap_or_else(|| panic!("{text}"));
        let figure: f64 = line
            .split("= ")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(
            (figure / s0 - 1.0).abs() < 1e-3,
            "check {figure} against the run's {s0}"
        );
        assert!(text.contains("the run will warn at t = 0"), "{text}");
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let eikonal = root.join("problems/eikonal_2d.kpde");
    let out = kpde(
        d,
        &[
            "run",
            eikonal.to_str().unwrap(),
            "--set",
            "kernel.order=8",
            "--h",
            "2^-6",
            "--eps",
            "2^-4",
            "--out",
            "out",
            "--json",
        ],
    );
    assert_eq!(out.code, 0, "{}", out.stderr);
    let w = &warnings(&out.summary)[0];
    assert_eq!(
        (w["kind"].as_str(), w["t"].as_f64()),
        (Some("initial"), Some(0.0)),
        "{w}"
    );
    assert!(
        w["message"]
            .as_str()
            .unwrap()
            .contains("smallest scale spans only 1.60 grid spacings"),
        "{w}"
    );
    // The same file at its defaults: S0 = 1.1e-3, silent.
    let quiet = kpde(d, &["run", eikonal.to_str().unwrap(), "--out", "out", "--json"]);
    assert!(warnings(&quiet.summary).is_empty(), "{:?}", quiet.summary["warnings"]);
    assert!(quiet.summary["initial_reconstruction_error"].as_f64().unwrap() < 2e-3);
}

#[test]
fn a_short_run_is_checked_often_enough_to_catch_a_leak_on_time() {
    // A 2-D bump carried out through the right edge in 18 steps (dt = 1/18): with a check
    // every 10 steps the edge guard first looked at t = 0.556 (when the band held far more
    // than the threshold); checked at least 50 times a run, it fires at the step the band
    // crosses the threshold, t = 1/3 (at t = 5/18 it is still below).
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let text = "dim = 2\n[pde]\nf = \"rho_x\"\ninitial = \"max(0, 1 - ((x - 0.3)^2 + y^2)/0.16)^5\"\n\
                [domain]\nlower = [-1, -1]\nupper = [1, 1]\nt_end = 1\n[discretisation]\nh = \"2^-6\"\neps = \"2^-3\"\n";
    std::fs::write(d.join("leak.kpde"), text).unwrap();
    let out = kpde(d, &["run", "leak.kpde", "--out", "out", "--json"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert_eq!(out.summary["steps"], 18);
    let w = &warnings(&out.summary)[0];
    assert_eq!(w["kind"], "edge");
    let t = w["t"].as_f64().unwrap();
    assert!((t - 1.0 / 3.0).abs() < 1e-9, "t = {t}");
    // Stopped at t = 0.25, before the band crosses the threshold, nothing fires.
    let early = kpde(d, &["run", "leak.kpde", "--t-end", "0.25", "--out", "out", "--json"]);
    assert!(warnings(&early.summary).is_empty(), "{:?}", early.summary["warnings"]);
}
