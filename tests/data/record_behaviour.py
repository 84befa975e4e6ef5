#!/usr/bin/env python3
"""Record what every problem file computes, for tests/behaviour.rs.

    python3 tests/data/record_behaviour.py target/release/kpde > tests/data/behaviour.json

Each problems/*.kpde is run at its defaults with `--threads 2` and `--engine direct`, then
`--engine fft`; recorded are the --json summary without the timings (wall_seconds) and the
FNV-1a 64 hash of the final coefficients (state.bin). tests/behaviour.rs runs the same
commands with the binary under test and demands the same figures and hashes. A change that
is meant to change the summation order regenerates this file and says by how much the
figures moved. To re-record some entries only, keeping the others as they are:

    python3 tests/data/record_behaviour.py target/release/kpde --update tests/data/behaviour.json \
        "problems/burgers.kpde fft" ...

(it rewrites the file in place, keeping each entry's keys, and prints the figures that moved).
"""
import json, os, subprocess, sys, tempfile, glob

def fnv1a64(data: bytes) -> str:
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"{h:016x}"

def record(kpde, root, rel, engine):
    with tempfile.TemporaryDirectory() as d:
        r = subprocess.run([kpde, "run", rel, "--threads", "2", "--engine", engine,
                            "--json", "--quiet", "--out", d],
                           cwd=root, capture_output=True, text=True, check=True)
        summary = json.loads(r.stdout)
        summary.pop("wall_seconds", None)
        with open(os.path.join(d, "state.bin"), "rb") as f:
            state = fnv1a64(f.read())
    return {"summary": summary, "state_fnv1a64": state}

def main():
    kpde = os.path.abspath(sys.argv[1])
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if len(sys.argv) > 3 and sys.argv[2] == "--update":
        path = sys.argv[3]
        with open(path) as f:
            out = json.load(f)
        for name in sys.argv[4:]:
            if name not in out:
                sys.exit(f"{name}: not an entry of {path}")
            rel, engine = name.split(" ")
            new = record(kpde, root, rel, engine)
            # The entry keeps its keys: later versions add figures (and timings) of their own.
            new["summary"] = {k: new["summary"].get(k) for k in out[name]["summary"]}
            for key, old in out[name]["summary"].items():
                if new["summary"].get(key) != old:
                    print(f"{name}: {key} {old} -> {new['summary'].get(key)}", file=sys.stderr)
            print(f"{name}: state {out[name]['state_fnv1a64']} -> {new['state_fnv1a64']}", file=sys.stderr)
            out[name] = new
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(out, f, indent=1, sort_keys=True)
            f.write("\n")
        os.replace(tmp, path)
        return
    out = {}
    for path in sorted(glob.glob(os.path.join(root, "problems", "*.kpde"))):
        rel = os.path.relpath(path, root)
        for engine in ("direct", "fft"):
            out[f"{rel} {engine}"] = record(kpde, root, rel, engine)
            print(f"{rel} {engine}: {out[f'{rel} {engine}']['state_fnv1a64']}", file=sys.stderr)
    json.dump(out, sys.stdout, indent=1, sort_keys=True)
    print()

main()
