#!/usr/bin/env bash
# Convergence tables of the problem library: error and observed order in ε with h = ε/R.
# Writes each table to out/convergence/<problem>/table.md and prints it.
#
#   bash benches/convergence_tables.sh
#
# 2-D problems: ε = 2^-2 … 2^-4 with h = ε/16; 3-D (P5): ε = 2^-1 … 2^-3 with h = ε/8 (the
# finest level has 154³ = 3.7 million points); 1-D (P4): ε = 2^-2 … 2^-5, h = ε/32.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet --bin kpde
run() {
  local name=$1; shift
  echo "## $name: kpde sweep problems/$name.kpde $*"
  /usr/bin/time -f "(%e s wall)" target/release/kpde sweep "problems/$name.kpde" --quiet --out "out/convergence/$name" "$@"
  echo
}
run burgers_bump --eps 2^-2:2^-5 --ratio 32
run transport_rotation_2d --eps 2^-2:2^-4 --ratio 16
run hamilton_jacobi_2d --eps 2^-2:2^-4 --ratio 16
run eikonal_regularised_2d --eps 2^-2:2^-4 --ratio 16
run lyapunov_pendulum_2d --eps 2^-2:2^-4 --ratio 16
run eikonal_2d --eps 2^-2:2^-4 --ratio 16
run transport_3d --eps 2^-1:2^-3 --ratio 8
