//! The method paper's Tables 3 and 4 (Burgers benchmark, §6), reproduced with the paper's
//! error definition (errata §4) and dt = 0.05·ε, for every entry with h ≥ 2⁻¹⁴.
//!
//! Tolerances (from the issue, based on an independent re-implementation, errata §4):
//! each series-B entry within 5 %, each series-A entry within 20 %, and the median
//! |ratio − 1| of each series at most 3 %. Series A's transition-zone entries (where the
//! quadrature term h^ℓ/ε^{ℓ+1} dominates) sit 8–15 % above the paper in the independent
//! check too, which is why A's per-entry band is wider than B's.
//!
//! Run with `cargo test --release --test paper_tables -- --nocapture` to see every entry.

use kpde::problem::benchmarks::{burgers, kernel, Series};
use kpde::solve::{solve, Discretisation, SolveOptions, TimeStep};

struct Entry {
    nu_h: i32,
    nu_eps: i32,
    paper: f64,
}

fn entries(series: &str) -> Vec<Entry> {
    let text = include_str!("../data/paper-tables.csv");
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0] == series).then(|| Entry {
                nu_h: f[1].parse().unwrap(),
                nu_eps: f[2].parse().unwrap(),
                paper: f[3].parse().unwrap(),
            })
        })
        .collect()
}

fn check_series(series: Series, name: &str, per_entry: f64, median_tol: f64, keep: impl Fn(&Entry) -> bool) {
    let all = entries(name);
    assert_eq!(all.len(), 46, "each table has 46 entries");
    let chosen: Vec<&Entry> = all.iter().filter(|e| e.nu_h >= -14 && keep(e)).collect();
    let problem = burgers(series);
    let mut devs = Vec::new();
    let mut failures = Vec::new();
    for e in &chosen {
        let scheme = Discretisation {
            kernel: kernel(series),
            h: 2f64.powi(e.nu_h),
            eps: 2f64.powi(e.nu_eps),
            reproduce: 0,
        };
        let opts = SolveOptions {
            time_step: TimeStep::EpsFraction(0.05),
            ..SolveOptions::default()
        };
        let sol = solve(&problem, &scheme, &opts).expect("benchmark solves");
        // The benchmark is smooth and its bump stays inside Ω₁: no guard may fire.
        assert!(
            sol.warnings.is_empty(),
            "h = 2^{}, eps = 2^{}: {:?}",
            e.nu_h,
            e.nu_eps,
            sol.warnings
        );
        let err = sol.errors.expect("exact solution known").linf_error;
        let ratio = err / e.paper;
        println!(
            "series {name}  h = 2^{:<3} eps = 2^{:<3} kpde {err:.3e}  paper {:.2e}  ratio {ratio:.4}  ({:.2} s)",
            e.nu_h, e.nu_eps, e.paper, sol.wall_seconds
        );
        devs.push((ratio - 1.0).abs());
        if (ratio - 1.0).abs() > per_entry {
            failures.push(format!("h=2^{} eps=2^{}: ratio {ratio:.4}", e.nu_h, e.nu_eps));
        }
    }
    devs.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let median = if devs.len() % 2 == 1 {
        devs[devs.len() / 2]
    } else {
        0.5 * (devs[devs.len() / 2 - 1] + devs[devs.len() / 2])
    };
    println!(
        "series {name}: {} entries, median |ratio - 1| = {:.4}, worst = {:.4}",
        devs.len(),
        median,
        devs.last().unwrap()
    );
    assert!(
        failures.is_empty(),
        "series {name}: entries outside ±{per_entry}: {failures:?}"
    );
    assert!(
        median <= median_tol,
        "series {name}: median |ratio - 1| = {median:.4} > {median_tol}"
    );
}

/// The four entries at h = 2⁻¹⁴ with ε ≤ 2⁻¹⁰ take about half the time of the 42 (many
/// steps at 32769 points); the default suite leaves them to the full run below.
fn in_default_suite(e: &Entry) -> bool {
    !(e.nu_h == -14 && e.nu_eps <= -10)
}

#[test]
fn table_4_series_b() {
    check_series(Series::B, "B", 0.05, 0.03, in_default_suite);
}

#[test]
fn table_3_series_a() {
    check_series(Series::A, "A", 0.20, 0.03, in_default_suite);
}

/// All 21 + 21 entries with h ≥ 2⁻¹⁴ (about 5 minutes on the 2-core machine):
/// `cargo test --release --test paper_tables -- --ignored --nocapture`
#[test]
#[ignore = "about 5 minutes; run with --ignored"]
fn tables_3_and_4_every_entry_with_h_at_least_2_pow_minus_14() {
    check_series(Series::B, "B", 0.05, 0.03, |_| true);
    check_series(Series::A, "A", 0.20, 0.03, |_| true);
}
