//! What a run writes, read back: CSV, VTK image data, the .pvd series, PNG pictures and
//! summary.json, checked by their values; and files are never half-written.

use approx::assert_abs_diff_eq;

use std::path::Path;
use std::process::Command;

const KPDE: &str = env!("CARGO_BIN_EXE_kpde");

const PROBLEM_2D: &str = r#"
title = "output test"
dim = 2
[pde]
f = "0.5*rho_x - 0.25*rho_y"
initial = "max(0, 1 - (x^2 + y^2)/0.36)^5"
exact = "max(0, 1 - ((x - 0.5*t)^2 + (y + 0.25*t)^2)/0.36)^5"
[domain]
lower = [-1.0, -1.25]
upper = [1.5, 1.0]
t_end = 0.5
[discretisation]
h = "2^-4"
eps = "2^-1"
[output]
dir = "res"
every = 0.25
"#;

fn run(dir: &Path, args: &[&str]) -> (i32, String, String) {
    let o = Command::new(KPDE).args(args).current_dir(dir).output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap()).collect())
        .collect();
    (header, rows)
}

/// The values of the DataArray called `name` in a .vti file.
fn vti_array(path: &Path, name: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap();
    let start = text.find(&format!("Name=\"{name}\"")).unwrap();
    let body = &text[start..];
    let open = body.find('>').unwrap() + 1;
    let close = body.find("</DataArray>").unwrap();
    body[open..close]
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect()
}

#[test]
fn a_2d_run_writes_csv_vti_pvd_png_and_summary_with_consistent_values() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("p.kpde"), PROBLEM_2D).unwrap();
    let (code, _, err) = run(dir.path(), &["run", "p.kpde", "--quiet"]);
    assert_eq!(code, 0, "{err}");
    let res = dir.path().join("res");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(res.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["status"], "ok");
    let files: Vec<String> = summary["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    for f in &files {
        assert!(res.join(f).is_file(), "summary lists {f}, which is missing");
    }
    // t = 0, 0.25, 0.5: three snapshots of each kind, a .pvd and the error picture.
    for k in 0..3 {
        for ext in ["csv", "vti", "png"] {
            assert!(files.contains(&format!("snapshot_{k:04}.{ext}")), "{files:?}");
        }
    }
    assert!(files.contains(&"snapshots.pvd".to_string()) && files.contains(&"error.png".to_string()));
    for f in files.iter().filter(|f| f.ends_with(".png")) {
        assert_eq!(&std::fs::read(res.join(f)).unwrap()[1..4], b"PNG", "{f}");
    }

    // The first snapshot holds the initial data: ρ_i(0) = ρ₀(x_i) = exact(0, x_i).
    let (header, rows) = read_csv(&res.join("snapshot_0000.csv"));
    assert_eq!(header, ["x", "y", "rho_i", "rho_rec", "exact", "error"]);
    let (nx, ny) = (41, 37); // (1.5 − (−1.0))/2⁻⁴ + 1, (1.0 − (−1.25))/2⁻⁴ + 1
    assert_eq!(rows.len(), nx * ny);
    for r in &rows {
        let rho0 = (1.0 - (r[0] * r[0] + r[1] * r[1]) / 0.36).max(0.0).powi(5);
        assert!((r[2] - rho0).abs() < 1e-14 && (r[4] - rho0).abs() < 1e-14, "{r:?}");
        assert_abs_diff_eq!(r[5], r[3] - r[4], epsilon = 1e-15);
    }

    // The last snapshot is at t_end: its largest |error| is the summary's linf_error_final.
    let (_, last) = read_csv(&res.join("snapshot_0002.csv"));
    let max_err = last.iter().fold(0.0f64, |m, r| m.max(r[5].abs()));
    let final_err = summary["linf_error_final"].as_f64().unwrap();
    assert!(
        (max_err - final_err).abs() <= 1e-6 * final_err,
        "{max_err} vs {final_err}"
    );
    assert!(summary["linf_error"].as_f64().unwrap() >= final_err);

    // VTK: x varies fastest; the value at (i, j) equals the CSV row of the same point.
    let vti = vti_array(&res.join("snapshot_0002.vti"), "rho_rec");
    assert_eq!(vti.len(), nx * ny);
    for (i, j) in [(0, 0), (5, 7), (nx - 1, 3), (20, ny - 1)] {
        let csv_row = &last[i * ny + j];
        assert_eq!(vti[j * nx + i], csv_row[3], "point ({i}, {j})");
    }
    let text = std::fs::read_to_string(res.join("snapshot_0002.vti")).unwrap();
    assert!(text.contains("WholeExtent=\"0 40 0 36 0 0\"") && text.contains("Origin=\"-1e0 -1.25e0 0e0\""));
    // The series lists the three files at increasing times ending at t_end.
    let pvd = std::fs::read_to_string(res.join("snapshots.pvd")).unwrap();
    let times: Vec<f64> = pvd
        .split("timestep=\"")
        .skip(1)
        .map(|s| s[..s.find('"').unwrap()].parse().unwrap())
        .collect();
    assert_eq!(times.len(), 3);
    assert_eq!(times[0], 0.0);
    assert!(
        times[1] >= 0.25 && times[1] < 0.5 && (times[2] - 0.5).abs() < 1e-12,
        "{times:?}"
    );
}

#[test]
fn a_failed_atomic_write_leaves_the_previous_file_and_no_temporary() {
    let dir = tempfile::tempdir().unwrap();
    // The target is a directory: the final rename fails after the data was written.
    let target = dir.path().join("summary.json");
    std::fs::create_dir(&target).unwrap();
    std::fs::write(target.join("keep"), "old").unwrap();
    assert!(kpde::output::write_atomic(&target, b"new").is_err());
    assert_eq!(std::fs::read_to_string(target.join("keep")).unwrap(), "old");
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(leftovers.len(), 1, "no temporary file may remain: {leftovers:?}");
    // And a successful write replaces a file whole.
    let f = dir.path().join("a.csv");
    std::fs::write(&f, "old").unwrap();
    kpde::output::write_atomic(&f, b"new contents").unwrap();
    assert_eq!(std::fs::read_to_string(&f).unwrap(), "new contents");
}

#[test]
fn a_run_killed_while_writing_leaves_only_complete_files() {
    // Many large snapshots; the process is killed (SIGKILL) in the middle. Every file under
    // its final name must parse completely; only a temporary (dot-)file may be partial.
    let dir = tempfile::tempdir().unwrap();
    let text = PROBLEM_2D
        .replace("h = \"2^-4\"", "h = \"2^-6\"")
        .replace("eps = \"2^-1\"", "eps = \"2^-3\"")
        .replace("every = 0.25", "every = 0.01")
        .replace("t_end = 0.5", "t_end = 5.0");
    std::fs::write(dir.path().join("p.kpde"), text).unwrap();
    let mut child = Command::new(KPDE)
        .args(["run", "p.kpde", "--quiet"])
        .current_dir(dir.path())
        .spawn()
        .unwrap();
    let res = dir.path().join("res");
    let start = std::time::Instant::now();
    // Wait until a few snapshots exist, then kill.
    loop {
        let n = std::fs::read_dir(&res).map(|d| d.count()).unwrap_or(0);
        if n >= 6 || start.elapsed().as_secs() > 60 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let mut checked = 0;
    for e in std::fs::read_dir(&res).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with('.') || name.contains(".tmp-") {
            continue; // a temporary being written when the process died
        }
        if name.ends_with(".csv") {
            let (h, rows) = read_csv(&p);
            assert_eq!(h.len(), 6, "{name}");
            assert_eq!(rows.len(), 161 * 145, "{name} is incomplete");
            checked += 1;
        } else if name.ends_with(".vti") {
            let t = std::fs::read_to_string(&p).unwrap();
            assert!(t.trim_end().ends_with("</VTKFile>"), "{name} is incomplete");
            assert_eq!(vti_array(&p, "rho_rec").len(), 161 * 145, "{name}");
            checked += 1;
        } else if name.ends_with(".png") {
            let b = std::fs::read(&p).unwrap();
            assert_eq!(&b[b.len() - 8..b.len() - 4], b"IEND", "{name} is incomplete");
            checked += 1;
        }
    }
    assert!(
        checked >= 3,
        "the test must see files written before the kill ({checked})"
    );
}

#[test]
fn plot_redraws_from_saved_snapshots_and_makes_a_gif() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("p.kpde"), PROBLEM_2D).unwrap();
    let (code, _, err) = run(dir.path(), &["run", "p.kpde", "--quiet"]);
    assert_eq!(code, 0, "{err}");
    let res = dir.path().join("res");
    for k in 0..3 {
        std::fs::remove_file(res.join(format!("snapshot_{k:04}.png"))).unwrap();
    }
    let (code, out, err) = run(dir.path(), &["plot", "res", "--gif"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("snapshots.gif"), "{out}");
    for k in 0..3 {
        assert_eq!(
            &std::fs::read(res.join(format!("snapshot_{k:04}.png"))).unwrap()[1..4],
            b"PNG"
        );
    }
    assert_eq!(&std::fs::read(res.join("snapshots.gif")).unwrap()[..3], b"GIF");
    let errors = std::fs::read_to_string(res.join("errors.csv")).unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(res.join("summary.json")).unwrap()).unwrap();
    // One line per step after the header.
    assert!(errors.starts_with("t,linf_error\n"));
    assert_eq!(errors.lines().count() as u64, 1 + summary["steps"].as_u64().unwrap());
    assert!(std::fs::read_to_string(res.join("error.svg"))
        .unwrap()
        .starts_with("<svg"));
    let (code, _, err) = run(dir.path(), &["plot", "nowhere"]);
    assert_eq!(code, 2, "{err}");
}
