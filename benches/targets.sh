#!/bin/bash
# Issue 18's whole-process targets: this checkout's release binary against a baseline
# binary (default: the 387b780 release in /tmp/base), alternating runs by benches/abba.py.
#
#   git worktree add -f /tmp/base 387b780 && (cd /tmp/base && cargo build --release)
#   cargo build --release && bash benches/targets.sh [BASELINE_BINARY]
#
# Prints medians and ratios for: series A at h = 2^-18 (300 steps), the rotation's quarter
# turn, transport_3d, two threads against one, and the problem-file-vs-native pair.
set -e
cd "$(dirname "$0")/.."
base=${1:-/tmp/base/target/release/kpde}
here=$(git rev-parse --short HEAD)
B="baseline|$base|"
H="$here|target/release/kpde|--no-estimate"
burgers=(problems/burgers.kpde --h 2^-18 --eps 2^-13 --dt "0.05*2^-13" --t-end "15*2^-13")
echo "== series A, h = 2^-18, 300 steps"
python3 benches/abba.py 5 "$B" "$H" -- "${burgers[@]}"
echo "== transport_rotation_2d, quarter turn"
python3 benches/abba.py 5 "$B" "$H" -- problems/transport_rotation_2d.kpde --h 2^-8 --eps 2^-5 --t-end "pi/2"
echo "== transport_3d"
python3 benches/abba.py 3 "$B" "$H" -- problems/transport_3d.kpde --h 2^-6 --eps 2^-3 --t-end 0.25
echo "== two threads against one"
python3 benches/abba.py 5 "one|target/release/kpde|--no-estimate --threads 1" \
    "two|target/release/kpde|--no-estimate --threads 2" -- "${burgers[@]}"
echo "== problem file against native"
bash benches/file_vs_native.sh 5
