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

/// The values of the DataArray called `name` in a .vti file, ASCII or appended raw binary
/// (VTK's layout read from the file's own header: UInt64 byte counts, little-endian).
fn vti_array(path: &Path, name: &str) -> Vec<f64> {
    let bytes = std::fs::read(path).unwrap();
    // The XML part ends where the raw data starts (after "_"), or at the end of the file.
    let xml_end = find(&bytes, b"<AppendedData").unwrap_or(bytes.len());
    let text = std::str::from_utf8(&bytes[..xml_end]).unwrap();
    let start = text.find(&format!("Name=\"{name}\"")).unwrap();
    let tag = &text[start..start + text[start..].find('>').unwrap()];
    if tag.contains("format=\"ascii\"") {
        let body = &text[start + tag.len() + 1..];
        let close = body.find("</DataArray>").unwrap();
        return body[..close].split_whitespace().map(|v| v.parse().unwrap()).collect();
    }
    assert!(tag.contains("format=\"appended\""), "{tag}");
    assert!(text.contains("header_type=\"UInt64\"") && text.contains("byte_order=\"LittleEndian\""));
    let offset: usize = tag
        .split("offset=\"")
        .nth(1)
        .unwrap()
        .split('"')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let head = &bytes[xml_end..];
    assert!(head.starts_with(b"<AppendedData encoding=\"raw\">"));
    let data = xml_end + head.iter().position(|&b| b == b'_').unwrap() + 1 + offset;
    let n = u64::from_le_bytes(bytes[data..data + 8].try_into().unwrap()) as usize;
    assert_eq!(n % 8, 0);
    bytes[data + 8..data + 8 + n]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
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
    let bytes = std::fs::read(res.join("snapshot_0002.vti")).unwrap();
    let text = String::from_utf8_lossy(&bytes);
    assert!(text.contains("WholeExtent=\"0 40 0 36 0 0\"") && text.contains("Origin=\"-1e0 -1.25e0 0e0\""));
    assert!(bytes.ends_with(b"</AppendedData>\n</VTKFile>\n"));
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

const PROBLEM_3D: &str = r#"
title = "output test, 3-D"
dim = 3
[pde]
f = "0.5*rho_x - 0.25*rho_y + 0.125*rho_z"
initial = "max(0, 1 - (x^2 + 2*y^2 + 3*z^2)/0.5)^4"
exact = "max(0, 1 - ((x - 0.5*t)^2 + 2*(y + 0.25*t)^2 + 3*(z - 0.125*t)^2)/0.5)^4"
[domain]
lower = [-1.0, -0.75, -0.5]
upper = [1.0, 0.75, 0.5]
t_end = 0.125
[discretisation]
h = "2^-3"
eps = "2^-1"
[output]
dir = "res"
"#;

/// Every array of every `.vti` snapshot is the same in the two encodings (bit for bit), and
/// in 3-D the points are in VTK's order: x fastest, then y, then z (checked against the
/// initial data computed here from its formula, on a box with three different lengths).
#[test]
fn binary_and_ascii_vti_hold_the_same_values_in_vtk_order() {
    for (problem, shape) in [(PROBLEM_2D, vec![41, 37]), (PROBLEM_3D, vec![17, 13, 9])] {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("b.kpde"), problem).unwrap();
        std::fs::write(
            dir.path().join("a.kpde"),
            problem.replace("dir = \"res\"", "dir = \"res-ascii\"\nvtk = \"ascii\""),
        )
        .unwrap();
        for f in ["b.kpde", "a.kpde"] {
            let (code, _, err) = run(dir.path(), &["run", f, "--quiet", "--no-estimate"]);
            assert_eq!(code, 0, "{err}");
        }
        let (bin, asc) = (dir.path().join("res"), dir.path().join("res-ascii"));
        let points: usize = shape.iter().product();
        let mut compared = 0;
        for k in 0..2 {
            let name = format!("snapshot_{k:04}.vti");
            assert!(std::fs::read_to_string(asc.join(&name))
                .unwrap()
                .contains("format=\"ascii\""));
            for array in ["rho_rec", "rho_i", "exact", "error"] {
                let (b, a) = (vti_array(&bin.join(&name), array), vti_array(&asc.join(&name), array));
                assert_eq!(b.len(), points, "{name} {array}");
                let same = b.iter().zip(&a).all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(same, "{name} {array}: binary and ASCII differ");
                compared += 1;
            }
        }
        assert_eq!(compared, 8);
        if shape.len() == 3 {
            let exact0 = vti_array(&bin.join("snapshot_0000.vti"), "exact");
            let (lo, h) = ([-1.0, -0.75, -0.5], 0.125);
            let mut idx = 0;
            for k in 0..shape[2] {
                for j in 0..shape[1] {
                    for i in 0..shape[0] {
                        let (x, y, z) = (lo[0] + i as f64 * h, lo[1] + j as f64 * h, lo[2] + k as f64 * h);
                        let want = (1.0 - (x * x + 2.0 * y * y + 3.0 * z * z) / 0.5).max(0.0).powi(4);
                        assert!((exact0[idx] - want).abs() < 1e-14, "({i}, {j}, {k})");
                        idx += 1;
                    }
                }
            }
            // Binary: 8 bytes a value plus an 8-byte length per array, against ≈ 23 in text.
            let (nb, na) = (
                std::fs::metadata(bin.join("snapshot_0001.vti")).unwrap().len() as usize,
                std::fs::metadata(asc.join("snapshot_0001.vti")).unwrap().len() as usize,
            );
            assert!(nb > 4 * 8 * points && nb < 4 * 8 * points + 2000, "{nb}");
            assert!(na > 2 * nb, "{na} vs {nb}");
        }
    }
}

#[test]
fn an_unknown_vtk_encoding_is_refused_with_its_key_and_the_choices() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("p.kpde"),
        PROBLEM_2D.replace("every = 0.25", "every = 0.25\nvtk = \"base64\""),
    )
    .unwrap();
    let (code, _, err) = run(dir.path(), &["run", "p.kpde", "--quiet"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("p.kpde")
            && err.contains("output.vtk")
            && err.contains("\"base64\"")
            && err.contains("\"binary\" or \"ascii\""),
        "{err}"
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
            let t = std::fs::read(&p).unwrap();
            assert!(t.ends_with(b"</VTKFile>\n"), "{name} is incomplete");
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

/// Snapshot files are written in the background, one at a time: after `finish` every
/// listed file is complete and in the order written, and a write that fails (here the
/// target name is taken by a directory) becomes the writer's error, naming the file, and
/// leaves the list, while the writes before it stand.
#[test]
fn background_snapshot_writes_complete_in_order_and_report_a_failure() {
    use kpde::output::snapshots::SnapshotWriter;
    use kpde::solve::Observer;
    let grid = kpde::grid::Grid::new(&[-1.0, -1.0], &[1.0, 1.0], 0.0625).unwrap();
    let n = grid.len();
    let state: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
    for fail in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        if fail {
            std::fs::create_dir(dir.path().join("snapshot_0001.vti")).unwrap();
        }
        let mut w = SnapshotWriter::new(dir.path(), grid.clone(), Some(0.5), false, "t");
        for (k, t) in [0.0, 0.5, 1.0].into_iter().enumerate() {
            w.step(t, k as u64, 0.5, Some(0.0));
            w.snapshot(t, k as u64, &state, &state, None);
        }
        w.finish();
        let names: Vec<String> = w
            .files
            .iter()
            .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        for f in &w.files {
            assert!(f.is_file(), "{} is listed but missing", f.display());
        }
        if fail {
            let e = w.error.clone().expect("the failed write is reported");
            assert!(e.contains("snapshot_0001.vti"), "{e}");
            assert_eq!(
                &names[..3],
                ["snapshot_0000.csv", "snapshot_0000.vti", "snapshot_0001.csv"]
            );
            assert!(!names.contains(&"snapshot_0001.vti".to_string()), "{names:?}");
        } else {
            assert!(w.error.is_none(), "{:?}", w.error);
            let want: Vec<String> = (0..3)
                .flat_map(|k| [format!("snapshot_{k:04}.csv"), format!("snapshot_{k:04}.vti")])
                .chain(["snapshots.pvd".to_string(), "errors.csv".to_string()])
                .collect();
            assert_eq!(names, want);
            assert_eq!(vti_array(&dir.path().join("snapshot_0002.vti"), "rho_i").len(), n);
        }
        let leftovers = std::fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().contains(".tmp-"))
            .count();
        assert_eq!(leftovers, 0, "no temporary may remain");
    }
}

/// The sweep's heat map of a single entry (or of entries with the same error): a colour
/// scale of width zero must not break the picture (it panicked in the colour map before).
#[test]
fn a_heat_map_of_one_entry_or_equal_entries_is_drawn() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [&[(f64, f64, Option<f64>)]; 2] = [
        &[(2f64.powi(-18), 2f64.powi(-9), Some(1.8e-3))],
        &[
            (2f64.powi(-10), 2f64.powi(-6), Some(1e-4)),
            (2f64.powi(-11), 2f64.powi(-6), Some(1e-4)),
        ],
    ];
    for (k, cells) in cases.iter().enumerate() {
        let path = dir.path().join(format!("heat{k}.png"));
        kpde::output::heatmap_png(&path, cells, "one entry").unwrap();
        assert_eq!(&std::fs::read(&path).unwrap()[1..4], b"PNG", "case {k}");
    }
    // Nothing to draw is an error, not a panic.
    let none = kpde::output::heatmap_png(
        &dir.path().join("none.png"),
        &[(2f64.powi(-10), 2f64.powi(-6), None)],
        "none",
    );
    assert!(none.unwrap_err().to_string().contains("finite error"));
}
