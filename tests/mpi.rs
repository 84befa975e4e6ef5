//! Distributed runs against single-process runs (only with `--features mpi`; needs
//! `mpirun` from OpenMPI). `.ci/run` runs these with 2 ranks:
//!
//!     cargo test --release --features mpi --test mpi
#![cfg(feature = "mpi")]

use std::process::Command;

const KPDE: &str = env!("CARGO_BIN_EXE_kpde");

fn json(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "exit {:?}: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object on stdout")
}

fn single(args: &[&str]) -> std::process::Output {
    Command::new(KPDE).args(args).output().expect("kpde runs")
}

fn mpirun(ranks: usize, args: &[&str]) -> std::process::Output {
    Command::new("mpirun")
        // Root in CI containers; more ranks than cores on small machines.
        .args([
            "--allow-run-as-root",
            "--oversubscribe",
            "-np",
            &ranks.to_string(),
            KPDE,
        ])
        .args(args)
        .output()
        .expect("mpirun (OpenMPI) is on PATH")
}

const FIELDS: [&str; 7] = [
    "linf_error",
    "linf_coef_error",
    "linf_error_final",
    "l2_error_final",
    "linf_coef_error_final",
    "l2_coef_error_final",
    "linf_error_t",
];

fn compare(file: &str, extra: &[&str]) {
    let dir1 = tempfile::tempdir().unwrap();
    let dir2 = tempfile::tempdir().unwrap();
    let mut a = vec!["run", file, "--json", "--out"];
    let mut b = a.clone();
    a.push(dir1.path().to_str().unwrap());
    b.push(dir2.path().to_str().unwrap());
    a.extend_from_slice(extra);
    b.extend_from_slice(extra);
    let one = json(&single(&a));
    let two = json(&mpirun(2, &b));
    assert_eq!(two["ranks"], 2, "{file}: not a distributed run: {two}");
    assert_eq!(one["steps"], two["steps"], "{file}");
    assert_eq!(one["dt"], two["dt"], "{file}");
    assert_eq!(one["engine"], two["engine"], "{file}");
    for key in FIELDS {
        let (x, y) = (one[key].as_f64().unwrap(), two[key].as_f64().unwrap());
        let rel = (x - y).abs() / x.abs().max(1e-300);
        assert!(
            rel <= 1e-12,
            "{file} {extra:?}: {key} {x:e} (1 process) vs {y:e} (2 ranks): {rel:e}"
        );
    }
    assert_eq!(one["linf_error_x"], two["linf_error_x"], "{file}");
    // The pieces: one per rank, named in the master, extents tiling the grid along the split axis.
    let master = std::fs::read_to_string(dir2.path().join("final.pvti")).unwrap();
    for r in 0..2 {
        let piece = format!("final_rank{r:04}.vti");
        assert!(master.contains(&piece), "{master}");
        let text = std::fs::read_to_string(dir2.path().join(&piece)).unwrap();
        assert!(text.trim_end().ends_with("</VTKFile>"));
    }
    let shape: Vec<u64> = one["shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    let n0 = shape[0];
    let first = n0.div_ceil(2);
    assert!(
        master.contains(&format!("Piece Extent=\"0 {} ", first - 1))
            && master.contains(&format!("Piece Extent=\"{first} {} ", n0 - 1)),
        "{master}"
    );
}

#[test]
fn two_ranks_give_the_single_process_errors_in_1_2_and_3_d() {
    // 3-D with the engine kpde picks (FFT here: transforms of different sizes, so the errors
    // agree to rounding, ~1e-15); 2-D and 1-D with the direct engine (the same operations
    // at every owned point: equal but for the order of the L2 sums).
    compare("problems/transport_3d.kpde", &[]);
    compare("problems/hamilton_jacobi_2d.kpde", &["--engine", "direct"]);
    compare("problems/burgers_bump.kpde", &[]);
    compare(
        "problems/transport_rotation_2d.kpde",
        &["--t-end", "0.5", "--engine", "direct"],
    );
}

#[test]
fn what_a_distributed_run_cannot_do_is_refused_with_exit_2() {
    // More ranks than the halo allows: 17 points on the split axis (4 per rank), m = 7.
    let out = mpirun(
        4,
        &[
            "run",
            "problems/burgers_bump.kpde",
            "--h",
            "2^-2",
            "--eps",
            "2^1",
            "--json",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("narrower than the halo"), "{err}");
    // Adaptive stepping.
    let out = mpirun(
        2,
        &[
            "run",
            "problems/burgers_bump.kpde",
            "--scheme",
            "bs32",
            "--set",
            "time.rtol=1e-6",
            "--json",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("adaptive stepping is not available"), "{err}");
    // Resume.
    let out = mpirun(2, &["run", "--resume", "out/nowhere"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("not available in distributed"), "{err}");
}
