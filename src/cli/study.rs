//! The study commands: `sweep`, `bench`, `kernels`, `plot` — each calls one library
//! function and prints its report.

use super::args::{BenchArgs, KernelArgs, PlotArgs, SweepArgs};
use crate::{bad_input, calibration, engine};
use kpde::sweep::{parse_range, Source, SweepRequest};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `--h`/`--eps` values: a range A:B of powers of two or a list.
fn values(flag: &str, v: &Option<String>) -> Result<Option<Vec<f64>>, ExitCode> {
    let constant = |s: &str| kpde::expr::Definitions::new(1).constant(s);
    match v {
        None => Ok(None),
        Some(t) => parse_range(t, &constant)
            .map(Some)
            .map_err(|e| bad_input(format!("{flag} {t}: {e}"))),
    }
}

/// The output directory of `kpde sweep`/`bench`: `--out`, or `out/<kind>-<file stem>`;
/// checked for writability.
fn output_dir(out: &Option<PathBuf>, file: &Path, kind: &str) -> Result<PathBuf, ExitCode> {
    let dir = out.clone().unwrap_or_else(|| {
        let stem = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        PathBuf::from(format!("out/{kind}-{stem}"))
    });
    kpde::files::check_writable(&dir)
        .map_err(|e| bad_input(format!("output directory '{}' is not writable: {e}", dir.display())))?;
    Ok(dir)
}

pub fn sweep(args: SweepArgs) -> ExitCode {
    let compare_paper = match args.compare.as_deref() {
        None => false,
        Some("paper") => true,
        Some(other) => return bad_input(format!("--compare {other}: expected 'paper'")),
    };
    let (h, eps) = match (values("--h", &args.h), values("--eps", &args.eps)) {
        (Ok(h), Ok(e)) => (h, e),
        (Err(c), _) | (_, Err(c)) => return c,
    };
    let req = SweepRequest {
        file: args.file.clone(),
        h,
        eps,
        ratio: args.ratio,
        paper_table: args.paper_table,
        fit_paper_values: args.fit_paper_values,
        compare_paper,
        dt_over_eps: args.dt_over_eps,
        jobs: args.jobs.unwrap_or_else(rayon::current_num_threads).max(1),
        set: args.set.clone(),
        direct_over_fft: calibration().direct_over_fft,
    };
    // Paper values never pass as computed results: they get a directory of their own.
    let kind = if args.fit_paper_values { "paper-fit" } else { "sweep" };
    let out_dir = match output_dir(&args.out, &args.file, kind) {
        Ok(d) => d,
        Err(c) => return c,
    };
    let quiet = args.quiet;
    if !quiet {
        eprintln!("kpde sweep: {} ...", args.file.display());
    }
    let report = kpde::sweep::sweep(&req, &|r| {
        if !quiet {
            match &r.outcome {
                Ok(v) => eprintln!(
                    "  h = {:e}, eps = {:e}: linf_error {:.4e} ({} points, {} steps, {:.1} s)",
                    r.h, r.eps, v.linf_error, v.points, v.steps, v.wall_seconds
                ),
                Err(e) => eprintln!("  h = {:e}, eps = {:e}: failed: {e}", r.h, r.eps),
            }
        }
    });
    let report = match report {
        Ok(r) => r,
        Err(e) => return bad_input(e),
    };
    if !quiet && !report.skipped.is_empty() && !args.only_eps_above_h {
        eprintln!("kpde sweep: skipped {} pairs with eps <= h", report.skipped.len());
    }
    if report.source == Source::Paper {
        println!("The paper's values (nothing was solved):\n");
    }
    println!("{}", report.markdown);
    match report.fit {
        Some(_) => println!("{}", report.fit_text),
        None => println!("fit: not enough entries (need 5)"),
    }
    println!("{} entries in {:.1} s", report.results.len(), report.wall_seconds);
    match report.write(&out_dir, &args.file.display().to_string()) {
        Ok(Some(e)) => eprintln!("warning: heat map not written: {e}"),
        Ok(None) if !quiet => eprintln!(
            "kpde sweep: wrote {}/{{table.csv, table.md, fit.json, heatmap.png}}",
            out_dir.display()
        ),
        Ok(None) => {}
        Err(e) => {
            eprintln!("error: could not write into {}: {e}", out_dir.display());
            return ExitCode::from(3);
        }
    }
    if report.results.iter().any(|r| r.outcome.is_err()) {
        return ExitCode::from(3);
    }
    ExitCode::SUCCESS
}

pub fn bench(args: BenchArgs) -> ExitCode {
    let file = args.file.display().to_string();
    let base = match kpde::problem::load::load_file(&args.file, &Default::default()) {
        Ok(l) => l,
        Err(e) => return bad_input(e),
    };
    if base.problem.exact.is_none() {
        return bad_input(format!(
            "{file}: pde.exact: a work-precision study needs the exact solution"
        ));
    }
    let engine = match engine(&args.engine) {
        Ok(e) => e,
        Err(c) => return c,
    };
    let pairs: Vec<(f64, f64)> = match (values("--h", &args.h), values("--eps", &args.eps)) {
        (Ok(Some(hs)), Ok(Some(es))) if hs.len() == es.len() => hs.into_iter().zip(es).collect(),
        (Ok(Some(hs)), Ok(Some(es))) => {
            return bad_input(format!(
                "--h has {} values and --eps {}; they are paired, so give as many of each",
                hs.len(),
                es.len()
            ))
        }
        (Ok(None), Ok(None)) => vec![
            (4.0 * base.h, 2.0 * base.eps),
            (2.0 * base.h, std::f64::consts::SQRT_2 * base.eps),
            (base.h, base.eps),
        ],
        (Err(c), _) | (_, Err(c)) => return c,
        _ => return bad_input("kpde bench: give both --h and --eps, or neither"),
    };
    let out_dir = match output_dir(&args.out, &args.file, "bench") {
        Ok(d) => d,
        Err(c) => return c,
    };
    let options = kpde::solve::SolveOptions {
        threads: args.threads,
        engine,
        direct_over_fft: calibration().direct_over_fft,
        ..Default::default()
    };
    println!("| h | ε | points | taps | steps | engine | wall (s) | linf_error | multiply-adds/s |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let rows = kpde::sweep::work_precision(&args.file, &pairs, &options, &mut |r| {
        let s = &r.solution;
        println!(
            "| {:e} | {:e} | {} | {} | {} | {} | {:.3} | {:.4e} | {:.3e} |",
            r.h,
            r.eps,
            s.points,
            s.taps,
            s.steps,
            s.engine,
            s.wall_seconds,
            r.linf_error,
            r.rate()
        );
    });
    let rows = match rows {
        Ok(r) => r,
        Err(kpde::sweep::EntryError::Load(e)) => return bad_input(e),
        Err(e) => {
            eprintln!("error: {file}: the solve failed: {e}");
            return ExitCode::from(3);
        }
    };
    let bytes = kpde::sweep::bench_csv(&rows);
    let plot: Vec<(f64, f64, String)> = rows
        .iter()
        .map(|r| (r.solution.wall_seconds, r.linf_error, r.label()))
        .collect();
    if let Err(e) = kpde::files::write_atomic(&out_dir.join("bench.csv"), &bytes) {
        eprintln!("error: could not write bench.csv: {e}");
        return ExitCode::from(3);
    }
    for name in ["bench.png", "bench.svg"] {
        match kpde::output::work_precision_png(&out_dir.join(name), &plot, &base.problem.title) {
            Ok(()) => eprintln!("kpde bench: wrote {}", out_dir.join(name).display()),
            Err(e) => eprintln!("warning: {name} not written: {e}"),
        }
    }
    ExitCode::SUCCESS
}

pub fn kernels(args: KernelArgs) -> ExitCode {
    if !(1..=kpde::grid::MAX_DIM).contains(&args.dim) {
        return bad_input(format!("--dim {}: expected 1 to {}", args.dim, kpde::grid::MAX_DIM));
    }
    let scales = match args
        .scales
        .as_deref()
        .map(|s| s.split(',').map(|v| v.trim().parse::<f64>()).collect())
    {
        None => None,
        Some(Ok(v)) => Some(v),
        Some(Err::<Vec<f64>, _>(e)) => {
            return bad_input(format!(
                "--scales {}: {e}; expected numbers separated by commas",
                args.scales.unwrap_or_default()
            ))
        }
    };
    let report = match kpde::kernel::KernelReport::new(args.dim, args.k, args.order, scales.as_deref()) {
        Ok(r) => r,
        Err(e) => return bad_input(format!("kpde kernels: {e}")),
    };
    print!("{report}");
    if let Some(p) = &args.plot {
        if let Err(e) = kpde::output::kernel_png(p, &report.kernel) {
            eprintln!("error: could not write {}: {e}", p.display());
            return ExitCode::from(3);
        }
        eprintln!("kpde kernels: wrote {}", p.display());
    }
    ExitCode::SUCCESS
}

pub fn plot(args: PlotArgs) -> ExitCode {
    use kpde::output::replot::{replot, ReplotError};
    match replot(&args.dir, args.gif) {
        Ok((files, warnings)) => {
            files.iter().for_each(|f| println!("wrote {}", f.display()));
            warnings.iter().for_each(|w| eprintln!("warning: {w}"));
            ExitCode::SUCCESS
        }
        Err(e @ ReplotError::Picture { .. }) => {
            eprintln!("error: {e}");
            ExitCode::from(3)
        }
        Err(e) => bad_input(e),
    }
}
