#!/usr/bin/env bash
# Wall time of `kpde run` on a problem file against the hand-written Rust closure of the
# same problem (examples/burgers_native.rs), alternating the two so that machine noise
# hits both alike. Prints every run, then medians and the ratio.
#
#   bash benches/file_vs_native.sh [RUNS]        (default 7)
#
# Same h, ε and time step on both sides: series A, h = 2^-12, ε = 2^-7, dt = 0.05·ε.
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-7}
cargo build --release --quiet --bin kpde --example burgers_native
kpde=(target/release/kpde run problems/burgers.kpde --h 2^-12 --eps 2^-7 --dt "0.05*2^-7" --json)
native=(target/release/examples/burgers_native --series A --h 2^-12 --eps 2^-7 --dt-over-eps 0.05)
now() { date +%s.%N; }
sub() { awk -v a="$1" -v b="$2" 'BEGIN {print a - b}'; }
div() { awk -v a="$1" -v b="$2" 'BEGIN {print a / b}'; }
file_wall=(); native_wall=(); file_solve=(); native_solve=()
for i in $(seq "$runs"); do
  t0=$(now); out=$("${kpde[@]}"); t1=$(now)
  file_wall+=("$(sub "$t1" "$t0")")
  file_solve+=("$(echo "$out" | sed -E 's/.*"wall_seconds":([0-9.e-]+).*/\1/')")
  t0=$(now); out=$("${native[@]}"); t1=$(now)
  native_wall+=("$(sub "$t1" "$t0")")
  native_solve+=("$(echo "$out" | awk '/^wall_seconds/ {print $2}')")
  printf 'run %d: file %.3f s (solve %.3f)   native %.3f s (solve %.3f)\n' "$i" \
    "${file_wall[-1]}" "${file_solve[-1]}" "${native_wall[-1]}" "${native_solve[-1]}"
done
median() { printf '%s\n' "$@" | sort -g | awk '{a[NR]=$1} END {print (NR%2 ? a[(NR+1)/2] : (a[NR/2]+a[NR/2+1])/2)}'; }
fw=$(median "${file_wall[@]}"); nw=$(median "${native_wall[@]}")
fs=$(median "${file_solve[@]}"); ns=$(median "${native_solve[@]}")
printf 'median process wall: file %.3f s, native %.3f s, ratio file/native %.3f\n' "$fw" "$nw" "$(div "$fw" "$nw")"
printf 'median solve wall:   file %.3f s, native %.3f s, ratio file/native %.3f\n' "$fs" "$ns" "$(div "$fs" "$ns")"
