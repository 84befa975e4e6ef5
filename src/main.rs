//! The `kpde` command line.

fn main() {
    eprintln!(
        "kpde {}: the command line arrives with the problem-file issue; see README.md",
        env!("CARGO_PKG_VERSION")
    );
    std::process::exit(2);
}
