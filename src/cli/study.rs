//! The study commands: `sweep`, `bench`, `kernels`, `plot` — each calls one library
//! function and prints its report.

use super::args::{BenchArgs, KernelArgs, PlotArgs, SweepArgs};
use crate::{bad_input, calibration, engine};
use kpde::sweep::{parse_range, SweepRequest};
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

/// `--out` or the study's default directory, checked for writability.
fn output_dir(out: &Option<PathBuf>, file: &Path, kind: &str) -> Result<PathBuf, ExitCode> {
    kpde::files::study_dir(out.as_deref(), file, kind).map_err(|e| bad_input(format!("output directory: {e}")))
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
    // Paper values never pass as computed results: they get a directory of their own.
    let kind = if args.fit_paper_values { "paper-fit" } else { "sweep" };
    let out_dir = match output_dir(&args.out, &args.file, kind) {
        Ok(d) => d,
        Err(c) => return c,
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
        keep: Some(kpde::sweep::Keep { dir: out_dir.clone() }), // finished entries, reused by a rerun
    };
    let quiet = args.quiet;
    if !quiet {
        eprintln!("kpde sweep: {} ...", args.file.display());
    }
    let report = kpde::sweep::sweep(&req, &|r| {
        if !quiet {
            eprintln!("  {r}");
        }
    });
    let report = match report {
        Ok(r) => r,
        Err(e) => return bad_input(e),
    };
    if !quiet && !report.skipped.is_empty() && !args.only_eps_above_h {
        eprintln!("kpde sweep: skipped {} pairs with eps <= h", report.skipped.len());
    }
    print!("{report}");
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
    let (h, eps) = match (values("--h", &args.h), values("--eps", &args.eps)) {
        (Ok(h), Ok(e)) => (h, e),
        (Err(c), _) | (_, Err(c)) => return c,
    };
    let (engine, out_dir) = match (engine(&args.engine), output_dir(&args.out, &args.file, "bench")) {
        (Ok(e), Ok(d)) => (e, d),
        (Err(c), _) | (_, Err(c)) => return c,
    };
    let reproduce = match args.reproduce.as_deref().map(|t| {
        t.split(',')
            .map(|v| v.trim().parse::<usize>())
            .collect::<Result<Vec<usize>, _>>()
    }) {
        None => None,
        Some(Ok(v)) => Some(v),
        Some(Err(e)) => {
            return bad_input(format!(
                "--reproduce {}: {e}; expected whole numbers separated by commas (0: the plain kernel)",
                args.reproduce.unwrap_or_default()
            ))
        }
    };
    let req = kpde::sweep::BenchRequest {
        file: args.file.clone(),
        h,
        eps,
        reproduce,
        options: kpde::solve::SolveOptions {
            threads: args.threads,
            engine,
            direct_over_fft: calibration().direct_over_fft,
            ..Default::default()
        },
        tol: args.tol,
    };
    // The table's head with its first row, so that a refused request prints only the error.
    let mut first = true;
    let report = match kpde::sweep::bench(&req, &mut |r| {
        if std::mem::take(&mut first) {
            println!("{}", kpde::sweep::BenchReport::HEADER);
        }
        println!("{}", r.table_row());
    }) {
        Ok(r) => r,
        Err(e @ kpde::sweep::BenchError::Solve { .. }) => {
            eprintln!("error: {e}");
            return ExitCode::from(3);
        }
        Err(e) => return bad_input(e),
    };
    if let Some(t) = &report.tol {
        println!(
            "--tol {:e}: h = {:e}, eps = {:e}, linf_error {:.4e}; pilots {:.3} s + run {:.3} s = {:.3} s (the red triangle)",
            t.plan.tol,
            t.plan.h,
            t.plan.eps,
            t.row.linf_error,
            t.plan.pilot_seconds,
            t.row.solution.wall_seconds,
            t.total_seconds()
        );
    }
    match report.write(&out_dir) {
        Ok(pictures) => {
            for (path, failed) in pictures {
                match failed {
                    None => eprintln!("kpde bench: wrote {}", path.display()),
                    Some(e) => eprintln!("warning: {} not written: {e}", path.display()),
                }
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: could not write bench.csv: {e}");
            ExitCode::from(3)
        }
    }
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
    if let Some(ratio) = args.eps_over_h {
        if !(ratio > 1.0 && ratio.is_finite()) {
            return bad_input(format!("--eps-over-h {ratio}: expected a finite number above 1"));
        }
        let plain = kpde::stencil::Stencil::new(&report.kernel, 1.0 / ratio, 1.0);
        let p = args.reproduce.unwrap_or(0);
        let corrected = match p {
            0 => None,
            p => match kpde::stencil::Stencil::build(&report.kernel, 1.0 / ratio, 1.0, p) {
                Ok(s) => Some(s),
                Err(e) => return bad_input(format!("--reproduce {p}: {e}")),
            },
        };
        let degree = p.max(report.kernel.order()) + 2;
        print!(
            "{}",
            kpde::stencil::report::StencilReport {
                plain,
                corrected,
                degree
            }
        );
    }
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
