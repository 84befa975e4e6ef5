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

/// Read a little-endian f64 file.
fn read_f64(path: &std::path::Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The final state of a distributed run put together from the ranks' `state_rankNNNN.bin`
/// and the boxes their pieces cover in `final.pvti`, in the grid's row-major order.
fn assembled_state(dir: &std::path::Path, shape: &[usize]) -> Vec<u8> {
    let master = std::fs::read_to_string(dir.join("final.pvti")).unwrap();
    let dim = shape.len();
    let total: usize = shape.iter().product();
    let mut out = vec![None; total];
    for piece in master.split("<Piece Extent=\"").skip(1) {
        let (extent, rest) = piece.split_once('"').unwrap();
        let e: Vec<usize> = extent.split(' ').map(|v| v.parse().unwrap()).collect();
        let rank: usize = rest.split("final_rank").nth(1).unwrap()[..4].parse().unwrap();
        let data = read_f64(&dir.join(format!("state_rank{rank:04}.bin")));
        let lo: Vec<usize> = (0..dim).map(|d| e[2 * d]).collect();
        let len: Vec<usize> = (0..dim).map(|d| e[2 * d + 1] + 1 - e[2 * d]).collect();
        assert_eq!(
            data.len(),
            8 * len.iter().product::<usize>(),
            "rank {rank}'s state and box disagree"
        );
        for (k, v) in data.chunks_exact(8).enumerate() {
            // k → multi-index in the box → global flat index.
            let mut rem = k;
            let mut g = 0;
            let mut idx = vec![0; dim];
            for d in (0..dim).rev() {
                idx[d] = lo[d] + rem % len[d];
                rem /= len[d];
            }
            for d in 0..dim {
                g = g * shape[d] + idx[d];
            }
            assert!(out[g].is_none(), "point {g} in two pieces");
            out[g] = Some(v.to_vec());
        }
    }
    out.into_iter()
        .enumerate()
        .flat_map(|(g, v)| v.unwrap_or_else(|| panic!("point {g} in no piece")))
        .collect()
}

fn compare(file: &str, extra: &[&str], ranks: usize, bitwise: bool) {
    let dir1 = tempfile::tempdir().unwrap();
    let dir2 = tempfile::tempdir().unwrap();
    let mut a = vec!["run", file, "--json", "--out"];
    let mut b = a.clone();
    a.push(dir1.path().to_str().unwrap());
    b.push(dir2.path().to_str().unwrap());
    a.extend_from_slice(extra);
    b.extend_from_slice(extra);
    let one = json(&single(&a));
    let two = json(&mpirun(ranks, &b));
    assert_eq!(two["ranks"], ranks, "{file}: not a distributed run: {two}");
    assert_eq!(one["steps"], two["steps"], "{file}");
    assert_eq!(one["dt"], two["dt"], "{file}");
    assert_eq!(one["engine"], two["engine"], "{file}");
    for key in FIELDS {
        let (x, y) = (one[key].as_f64().unwrap(), two[key].as_f64().unwrap());
        let rel = (x - y).abs() / x.abs().max(1e-300);
        assert!(
            rel <= 1e-12,
            "{file} {extra:?}: {key} {x:e} (1 process) vs {y:e} ({ranks} ranks): {rel:e}"
        );
    }
    assert_eq!(one["linf_error_x"], two["linf_error_x"], "{file}");
    // The guards' reductions are global: the same warnings, at the same t and x.
    assert_eq!(one["warnings"], two["warnings"], "{file}");
    assert_eq!(one["boundary"], two["boundary"], "{file}");
    let shape: Vec<usize> = one["shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    // Every rank's piece is named in the master and complete.
    let master = std::fs::read_to_string(dir2.path().join("final.pvti")).unwrap();
    for r in 0..ranks {
        let piece = format!("final_rank{r:04}.vti");
        assert!(master.contains(&piece), "{master}");
        // Binary (appended raw) by default: the XML's closing tag ends the file.
        let bytes = std::fs::read(dir2.path().join(&piece)).unwrap();
        assert!(
            bytes.ends_with(b"</AppendedData>\n</VTKFile>\n"),
            "{piece} is incomplete"
        );
    }
    // The pieces tile the grid (checked while assembling), and with the direct engine the
    // result is bitwise one process's: the same operations at every owned point, and the
    // skip's threshold taken from the global maximum.
    let joined = assembled_state(dir2.path(), &shape);
    if bitwise {
        let single = read_f64(&dir1.path().join("state.bin"));
        assert!(single == joined, "{file} on {ranks} ranks: final states differ");
    }
}

#[test]
fn two_ranks_give_the_single_process_errors_in_1_2_and_3_d() {
    // 3-D with the engine kpde picks (FFT here: transforms of different sizes, so the errors
    // agree to rounding, ~1e-15); 2-D and 1-D with the direct engine (the same operations
    // at every owned point: equal but for the order of the L2 sums).
    compare("problems/transport_3d.kpde", &[], 2, false);
    compare("problems/hamilton_jacobi_2d.kpde", &["--engine", "direct"], 2, true);
    compare("problems/burgers_bump.kpde", &[], 2, true);
    compare(
        "problems/transport_rotation_2d.kpde",
        &["--t-end", "0.5", "--engine", "direct"],
        2,
        true,
    );
    // Without the overlap (whole extended boxes after the exchange): the same.
    compare(
        "problems/hamilton_jacobi_2d.kpde",
        &["--engine", "direct", "--no-overlap"],
        2,
        true,
    );
}

#[test]
fn more_ranks_cut_more_axes_and_corners_travel_too() {
    // 2 × 2 in 2-D and 2 × 2 × 1 in 3-D: halos include the diagonal neighbours' corners;
    // 3 ranks in 1-D: a middle rank with two neighbours.
    compare("problems/hamilton_jacobi_2d.kpde", &["--engine", "direct"], 4, true);
    compare(
        "problems/transport_3d.kpde",
        &["--engine", "direct", "--h", "2^-4"],
        4,
        true,
    );
    compare("problems/burgers_bump.kpde", &[], 3, true);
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
    // Resume from nothing.
    let out = mpirun(2, &["run", "--resume", "out/nowhere"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("no usable checkpoint"), "{err}");
}

#[test]
fn sigusr1_checkpoints_every_rank_and_resume_with_the_same_ranks_ends_bitwise_like_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = |out: &str| -> Vec<String> {
        [
            "run",
            "problems/transport_rotation_2d.kpde",
            "--engine",
            "direct",
            "--t-end",
            "3.2",
            "--quiet",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([d.join(out).display().to_string()])
        .collect()
    };
    let full_args = args("full");
    let full = mpirun(2, &full_args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(full.status.success(), "{}", String::from_utf8_lossy(&full.stderr));
    // The same run, stopped by SIGUSR1 to mpirun (which forwards it to every rank) once the
    // quarter-turn snapshot exists.
    let part_args = args("part");
    let child = Command::new("mpirun")
        .args(["--allow-run-as-root", "--oversubscribe", "-np", "2", KPDE])
        .args(&part_args)
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while !d.join("part/snapshot_0001.pvti").exists() && start.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // SAFETY: a signal to our own child process.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGUSR1);
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("checkpoint of 2 ranks") && stderr.contains("mpirun -np 2 kpde run --resume"),
        "{stderr}"
    );
    let cp = d.join("part/checkpoint");
    for f in ["state_rank0000.bin", "state_rank0001.bin", "checkpoint.json"] {
        assert!(cp.join(f).is_file(), "{f} missing");
    }
    assert!(!d.join("part/summary.json").exists(), "no summary before the run ends");
    let part = d.join("part").display().to_string();

    // Another number of ranks, or no mpirun at all: refused, the checkpoint left as it was.
    let out = mpirun(3, &["run", "--resume", &part]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("written by 2 ranks") && err.contains("this run has 3"),
        "{err}"
    );
    let out = single(&["run", "--resume", &part]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("distributed run on 2 ranks"), "{err}");
    // A checkpoint without the rank count (a single process's) is not resumed under mpirun.
    let json = std::fs::read_to_string(cp.join("checkpoint.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
    v.as_object_mut().unwrap().remove("ranks");
    let other = d.join("other");
    std::fs::create_dir_all(other.join("checkpoint")).unwrap();
    std::fs::write(other.join("checkpoint/checkpoint.json"), v.to_string()).unwrap();
    let out = mpirun(2, &["run", "--resume", other.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("single-process run"), "{err}");

    // The same number: the result is the uninterrupted run's, bit for bit.
    let out = mpirun(2, &["run", "--resume", &part, "--quiet"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        assembled_state(&d.join("full"), &[385, 385]) == assembled_state(&d.join("part"), &[385, 385]),
        "the resumed final state differs from the uninterrupted one"
    );
    let read =
        |p: &str| -> serde_json::Value { serde_json::from_str(&std::fs::read_to_string(d.join(p)).unwrap()).unwrap() };
    let (a, b) = (read("full/summary.json"), read("part/summary.json"));
    for (k, v) in a.as_object().unwrap() {
        // Times differ from run to run; the share folding skipped counts the resumed
        // process's own evaluations (as in the single-process resume test of tests/cli.rs).
        if k.ends_with("_seconds") || k == "fold_skipped" {
            continue;
        }
        assert_eq!(Some(v), b.get(k), "summary field {k} differs");
    }
    assert_eq!(b["resumed"], true);
    for f in [
        "errors.csv",
        "snapshots.pvd",
        "snapshot_0002.pvti",
        "snapshot_0002_rank0001.vti",
    ] {
        assert!(
            std::fs::read(d.join("full").join(f)).unwrap() == std::fs::read(d.join("part").join(f)).unwrap(),
            "{f} differs"
        );
    }
    assert!(!cp.exists(), "the checkpoint is removed once used");
}

/// Periodic along x (never split), zero along y (split): a bump in y carried diagonally.
const CHANNEL: &str = r#"
dim = 2
[pde]
f = "rho_x + 0.5*rho_y"
initial = "exp(sin(2*pi*x))*bump(y)"
exact = "exp(sin(2*pi*(x - t)))*bump(y - 0.5*t)"
[functions]
"bump(s)" = "max(0, 1 - (s/0.3)^2)^5"
[domain]
lower = [0, -1]
upper = [1, 1]
boundary = ["periodic", "zero"]
t_end = 0.5
[kernel]
k = 2
order = 4
[discretisation]
h = "2^-6"
eps = "2^-3"
[time]
cfl = 0.5
"#;

#[test]
fn periodic_axes_stay_whole_on_each_rank_and_guards_agree() {
    let dir = tempfile::tempdir().unwrap();
    let channel = dir.path().join("channel.kpde");
    std::fs::write(&channel, CHANNEL).unwrap();
    let channel = channel.to_str().unwrap();
    compare(channel, &["--engine", "direct"], 2, true);
    compare(channel, &["--engine", "fft"], 2, false);
    compare(channel, &["--engine", "direct"], 3, true);
    // Guards firing under MPI: the 2-D drift template carried out of its box (one process
    // reports both guards at t = 2.857; compare() requires the same list from 2 ranks).
    let o = Command::new(KPDE)
        .current_dir(dir.path())
        .args(["new", "drift", "--dim", "2"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let drift = dir.path().join("drift.kpde");
    compare(
        drift.to_str().unwrap(),
        &["--t-end", "4", "--engine", "direct"],
        2,
        true,
    );
    // Every axis periodic: nothing to split.
    let out = mpirun(2, &["run", "problems/transport_periodic_2d.kpde", "--json"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("every axis is periodic"), "{err}");
}
