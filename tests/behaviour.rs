//! Behaviour is pinned: every problem file, at its defaults with `--threads 2` and each
//! engine, must give the figures and the final coefficients recorded in
//! `tests/data/behaviour.json` by `tests/data/record_behaviour.py` with the release binary of
//! 387b780 (before the library core was restructured).
//!
//! Compared exactly: every key of the recorded `--json` summary (a run may add keys), except
//! `wall_seconds` (a timing, not recorded) and the values of `fold_skipped` (the share of
//! instructions folding skipped depends on how rayon split the blocks between the threads:
//! two runs of the same binary differ in its third digit; its presence is checked), and the
//! FNV-1a 64 hash of `state.bin`. A change meant to alter the summation order regenerates
//! the file and says in its commit by how much the figures moved.
//!
//! Re-recorded since: the `fft` entries of the three 1-D files with long lines (burgers,
//! burgers_b, burgers_bump), when the 1-D FFT engine moved to overlap-save pieces (its
//! transforms and their rounding changed; the figures moved by at most 4.5e-7 relative, and
//! stay as close to the direct engine's as before: within 3.3e-7, 7.7e-11 and 1.9e-8); and
//! the `direct` entries of the five 2-D files, when the 2-D direct loop went by input rows
//! (src/stencil/direct/rows.rs: another summation order; the figures moved by at most
//! 4.3e-13 relative, eikonal_2d's error maximum moved to its mirror point x = 0.789 from
//! −0.789, and it has one point fewer where f's derivative is not finite (∇[ρ] exactly 0,
//! where the time-step estimate takes a Lipschitz bound): 128336 against 128337).
//!
//! One exception, with a bound: the two discrete L² errors at t_end (`l2_error_final`,
//! `l2_coef_error_final`) are sums of squares over the grid, which 387b780 combined with
//! rayon's `reduce`, in a tree shaped by work stealing — so they changed in the last bits
//! from run to run of the 387b780 binary itself when the machine was loaded (seen on CI).
//! The restructured loop merges the chunks in order, which is reproducible; against the
//! recorded figures they differ by at most 3.0e-16 relative (1–2 ulp), so they are compared
//! to 1e-15 relative. Everything else, the maxima and the final states included, is exact.
//!
//! The same runs check that no validity guard fires on these smooth files (their summaries'
//! `warnings` lists are empty).
//!
//! About a minute in all (18 runs).

use std::path::Path;
use std::process::Command;

fn fnv1a64(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    format!("{h:016x}")
}

#[test]
fn every_problem_file_computes_what_it_computed_before_the_restructuring() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let recorded: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("tests/data/behaviour.json")).unwrap()).unwrap();
    let recorded = recorded.as_object().unwrap();
    assert_eq!(recorded.len(), 18, "nine problem files, two engines");
    let mut failures = Vec::new();
    for (name, want) in recorded {
        let (file, engine) = name.split_once(' ').unwrap();
        let out = tempfile::tempdir().unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_kpde"))
            .current_dir(root)
            .args([
                "run",
                file,
                "--threads",
                "2",
                "--engine",
                engine,
                "--json",
                "--quiet",
                "--out",
            ])
            .arg(out.path())
            .output()
            .unwrap();
        assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
        let got: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        // Every shipped file is smooth and stays inside its box: the validity guards must
        // stay silent on it (issue 17).
        if got["warnings"] != serde_json::json!([]) {
            failures.push(format!("{name}: the guards fired: {}", got["warnings"]));
        }
        for (key, value) in want["summary"].as_object().unwrap() {
            match got.get(key) {
                None => failures.push(format!("{name}: summary lacks {key}")),
                Some(_) if key == "fold_skipped" => {}
                Some(v) if key == "l2_error_final" || key == "l2_coef_error_final" => {
                    let (v, w) = (v.as_f64().unwrap(), value.as_f64().unwrap());
                    if !approx::relative_eq!(v, w, epsilon = 0.0, max_relative = 1e-15) {
                        failures.push(format!("{name}: {key} = {v}, recorded {w}"));
                    }
                }
                // An object (the kernel) must match on every recorded field; fields added since
                // the recording (kernel.reproduce, 0 for these files) are not in it.
                Some(v) if v.is_object() && value.is_object() => {
                    for (sub, w) in value.as_object().unwrap() {
                        if v.get(sub) != Some(w) {
                            failures.push(format!("{name}: {key}.{sub} = {:?}, recorded {w}", v.get(sub)));
                        }
                    }
                }
                Some(v) if v != value => failures.push(format!("{name}: {key} = {v}, recorded {value}")),
                Some(_) => {}
            }
        }
        let state = fnv1a64(&std::fs::read(out.path().join("state.bin")).unwrap());
        if state != want["state_fnv1a64"].as_str().unwrap() {
            failures.push(format!(
                "{name}: state.bin hash {state}, recorded {}",
                want["state_fnv1a64"]
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
