#!/usr/bin/env python3
"""The playground's latency and overhead, measured over its API (no browser).

For each file in problems/ (or the files named):
  - first frame: from just before POST /api/runs to the first `frame` event on the run's
    stream (load, compile, plan, the initial coefficients and the t = 0 frame);
  - served: from just before the POST to the `done` event, at the default 100 frames, with the
    arrays the page asks for (all four in 1-D, `arrays=rec,error` in 2-D and 3-D);
  - CLI: the whole `kpde run FILE --json` process (with --out in a temporary folder, as the
    file asks for output; the served run writes none);
  - loop: the summaries' wall_seconds (the time loop alone) of the served run and the CLI's;
  - tail: from the last `frame` event to `done` (the error estimate's companion runs and the
    summary; 40 ms more when the server's sockets waited for delayed ACKs).
Each figure is the median of --repeat runs, served and CLI interleaved so that both see the
same machine. Usage (after cargo build --release):
    python3 benches/serve_latency.py [--repeat 5] [--encoding base64|json] [FILE ...]
"""

import argparse
import http.client
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.parse

ROOT = pathlib.Path(__file__).resolve().parents[1]
BIN = os.environ.get("KPDE_BIN", str(ROOT / "target" / "release" / "kpde"))


def served(url, text, name, encoding, frames):
    u = urllib.parse.urlparse(url)
    c = http.client.HTTPConnection(u.hostname, u.port, timeout=600)
    body = json.dumps({"problem": text, "name": name, "settings": {"frames": frames}})
    t0 = time.perf_counter()
    c.request("POST", "/api/runs", body, {"content-type": "application/json"})
    r = c.getresponse()
    answer = json.loads(r.read())
    assert r.status == 201, answer
    # The arrays the page asks for: [rho] and the error map in 2-D and 3-D, all four in 1-D.
    arrays = "&arrays=rec,error" if answer["dim"] > 1 else ""
    c.request("GET", f"/api/runs/{answer['id']}/events?encoding={encoding}{arrays}")
    r = c.getresponse()
    first = last = None
    event = None
    total = None
    for raw in r:
        line = raw.decode().rstrip("\r\n")
        if line.startswith("event:"):
            event = line[6:].strip()
            if event == "frame":
                last = time.perf_counter() - t0
                first = last if first is None else first
            if event in ("done", "failed", "cancelled"):
                total = time.perf_counter() - t0
                assert event == "done", event
        elif line.startswith("data:") and total is not None:
            c.close()
            return first, total, json.loads(line[5:])["summary"]["wall_seconds"], total - last
    raise RuntimeError("the stream ended without done")


def cli(path):
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        r = subprocess.run([BIN, "run", str(path), "--json", "--out", out], capture_output=True, text=True)
        t = time.perf_counter() - t0
    assert r.returncode == 0, r.stderr
    return t, json.loads(r.stdout)["wall_seconds"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--frames", type=int, default=100, help="frames per served run (the default is the API's)")
    ap.add_argument("--encoding", default="base64", help="the frames' encoding: base64 (the page's) or json")
    ap.add_argument("files", nargs="*")
    a = ap.parse_args()
    files = [pathlib.Path(f) for f in a.files] or sorted((ROOT / "problems").glob("*.kpde"))
    p = subprocess.Popen([BIN, "serve", "--port", "0"], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    url = p.stdout.readline().strip().removeprefix("kpde serve: ")
    print(f"# {BIN} serve at {url}; {a.frames} frames as {a.encoding}; medians of {a.repeat}", file=sys.stderr)
    print(
        f"{'file':<30} {'first frame':>12} {'served':>9} {'CLI':>9} {'served/CLI':>11}"
        f" {'loop served':>12} {'loop CLI':>9} {'tail':>9}"
    )
    try:
        for f in files:
            text = f.read_text()
            firsts, totals, loops, clis, cli_loops, tails = [], [], [], [], [], []
            for _ in range(a.repeat):
                first, total, loop, tail = served(url, text, f.name, a.encoding, a.frames)
                tails.append(tail)
                firsts.append(first)
                totals.append(total)
                loops.append(loop)
                t, loop = cli(f)
                clis.append(t)
                cli_loops.append(loop)
            m = statistics.median
            print(
                f"{f.name:<30} {m(firsts):>10.3f} s {m(totals):>7.3f} s {m(clis):>7.3f} s {m(totals) / m(clis):>11.2f}"
                f" {m(loops):>10.3f} s {m(cli_loops):>7.3f} s {m(tails):>7.3f} s",
                flush=True,
            )
    finally:
        p.terminate()
        p.wait(timeout=20)


if __name__ == "__main__":
    main()
