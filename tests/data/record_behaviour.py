#!/usr/bin/env python3
"""Record what every problem file computes, for tests/behaviour.rs.

    python3 tests/data/record_behaviour.py target/release/kpde > tests/data/behaviour.json

Each problems/*.kpde is run at its defaults with `--threads 2` and `--engine direct`, then
`--engine fft`; recorded are the --json summary without the timings (wall_seconds) and the
FNV-1a 64 hash of the final coefficients (state.bin). tests/behaviour.rs runs the same
commands with the binary under test and demands the same figures and hashes. A change that
is meant to change the summation order regenerates this file and says by how much the
figures moved.
"""
import json, os, subprocess, sys, tempfile, glob

def fnv1a64(data: bytes) -> str:
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"{h:016x}"

def main():
    kpde = os.path.abspath(sys.argv[1])
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = {}
    for path in sorted(glob.glob(os.path.join(root, "problems", "*.kpde"))):
        rel = os.path.relpath(path, root)
        for engine in ("direct", "fft"):
            with tempfile.TemporaryDirectory() as d:
                r = subprocess.run([kpde, "run", rel, "--threads", "2", "--engine", engine,
                                    "--json", "--quiet", "--out", d],
                                   cwd=root, capture_output=True, text=True, check=True)
                summary = json.loads(r.stdout)
                summary.pop("wall_seconds", None)
                with open(os.path.join(d, "state.bin"), "rb") as f:
                    state = fnv1a64(f.read())
            out[f"{rel} {engine}"] = {"summary": summary, "state_fnv1a64": state}
            print(f"{rel} {engine}: {state}", file=sys.stderr)
    json.dump(out, sys.stdout, indent=1, sort_keys=True)
    print()

main()
