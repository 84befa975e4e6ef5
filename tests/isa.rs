//! Which instruction-set paths this host runs, as one line in the test output (.ci/run runs
//! this test with --nocapture), and `KPDE_REQUIRE_ISA` enforced: set to `avx512`, `avx2` or
//! both (comma-separated), it fails here, and in every test that would skip that path, when
//! the CPU lacks it. The paths: the direct engine's AVX-512 and AVX2 loops beside the
//! portable one (`DirectIsa`), and the compiled expressions' assembled AVX-512 and AVX2 back
//! ends beside Cranelift and the interpreter (`Simd::detect`).

mod common;

use kpde::stencil::DirectIsa;

#[test]
fn the_instruction_set_paths_of_this_host() {
    let direct = DirectIsa::detect();
    let simd = kpde::expr::Simd::detect();
    let avx512 = direct == DirectIsa::Avx512;
    let avx2 = direct >= DirectIsa::Avx2;
    let yes = |b: bool| if b { "runs" } else { "SKIPPED (not on this CPU)" };
    println!(
        "instruction-set paths on this host: AVX-512 {}, AVX2 {}, portable runs (direct engine {direct:?}, \
         expressions {simd:?}); KPDE_REQUIRE_ISA={}",
        yes(avx512),
        yes(avx2),
        std::env::var("KPDE_REQUIRE_ISA").unwrap_or_default()
    );
    common::isa_runs("avx512", avx512);
    common::isa_runs("avx2", avx2);
}

/// Run by `a_required_path_the_cpu_lacks_fails_the_test` in a child process.
#[test]
#[ignore = "run by a_required_path_the_cpu_lacks_fails_the_test"]
fn pretend_the_avx2_path_is_missing() {
    assert!(!common::isa_runs("avx2", false));
}

#[test]
fn a_required_path_the_cpu_lacks_fails_the_test() {
    // The same skip with and without KPDE_REQUIRE_ISA naming it, in child processes of this
    // test binary (the variable is read when a test asks).
    let run = |require: &str| {
        std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "--ignored",
                "--exact",
                "pretend_the_avx2_path_is_missing",
                "--nocapture",
            ])
            .env("KPDE_REQUIRE_ISA", require)
            .output()
            .unwrap()
    };
    let skipped = run("");
    assert!(skipped.status.success());
    assert!(String::from_utf8_lossy(&skipped.stdout).contains("skipped: the avx2 path"));
    let required = run("avx512, AVX2");
    assert!(
        !required.status.success(),
        "the skip must fail when the path is required"
    );
    assert!(String::from_utf8_lossy(&required.stderr).contains("KPDE_REQUIRE_ISA"));
}
