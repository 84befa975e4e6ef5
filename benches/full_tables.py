"""Collect the full reproduction of the paper's Tables 3 and 4 (issue 18, item 6).

The entries are solved by

    cargo run --release -- sweep problems/burgers.kpde   --paper-table --out docs/tables-3-4-full/series-a
    cargo run --release -- sweep problems/burgers_b.kpde --paper-table --out docs/tables-3-4-full/series-b

(each finished entry is kept in the directory's entries/, so the sweeps can be stopped and
run again later to go on; add `--h 2^-9:2^-16`, say, to take the cheap rows first). This
script reads the kept entries of both directories (entries/*.json, with dt = 0.05 eps and no
--set) and writes

    docs/tables-3-4-full.csv   series,nu_h,nu_eps,linf_error,paper,ratio,wall_seconds
    docs/tables-3-4-full.md    the same as a Markdown table, with the count and summed time

    python3 benches/full_tables.py [DIR] [--note TEXT]   (DIR: default docs/tables-3-4-full)

--note adds TEXT (where and with what the entries ran, say) below the Markdown table's
summary line.

It prints how many of the paper's 92 entries are there, their summed wall time, and the
entries outside tests/paper_tables.rs's tolerances for the rows it checks (series A within
20 %, series B within 5 % of the paper).
"""
import csv
import json
import math
import os
import sys

args = sys.argv[1:]
note = None
if "--note" in args:
    i = args.index("--note")
    if i + 1 >= len(args):
        sys.exit("--note: expected the text to add")
    note = args[i + 1]
    del args[i : i + 2]
root = args[0] if args else "docs/tables-3-4-full"
paper = {}
with open("data/paper-tables.csv") as f:
    for r in csv.DictReader(f):
        paper[(r["series"], int(r["nu_h"]), int(r["nu_eps"]))] = float(r["linf_error"])
rows = []
for series, sub in (("A", "series-a"), ("B", "series-b")):
    # The kept entries (one JSON file per finished entry) are the record: a sweep's
    # table.csv holds only the entries of its own invocation.
    folder = os.path.join(root, sub, "entries")
    if not os.path.isdir(folder):
        print(f"{folder}: missing (series {series} not run yet)")
        continue
    for name in sorted(os.listdir(folder)):
        if not name.endswith(".json"):
            continue
        with open(os.path.join(folder, name)) as f:
            e = json.load(f)
        if e.get("dt_over_eps") != 0.05 or e.get("set"):
            continue
        nu_h, nu_eps = round(math.log2(e["h"])), round(math.log2(e["eps"]))
        if (series, nu_h, nu_eps) not in paper:
            continue
        v = e["values"]
        p = paper[(series, nu_h, nu_eps)]
        rows.append(
            {
                "series": series,
                "nu_h": nu_h,
                "nu_eps": nu_eps,
                "linf_error": v["linf_error"],
                "paper": p,
                "ratio": v["linf_error"] / p,
                "wall_seconds": v["wall_seconds"],
            }
        )
rows.sort(key=lambda r: (r["series"], -r["nu_h"], -r["nu_eps"]))
paper_entries = 0
with open("data/paper-tables.csv") as f:
    paper_entries = sum(1 for _ in csv.DictReader(f))

fields = ["series", "nu_h", "nu_eps", "linf_error", "paper", "ratio", "wall_seconds"]
tmp = os.path.join("docs", "tables-3-4-full.csv.tmp")
with open(tmp, "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=fields)
    w.writeheader()
    for r in rows:
        w.writerow(
            {
                **r,
                "linf_error": f"{r['linf_error']:.6e}",
                "ratio": f"{r['ratio']:.4f}",
                "wall_seconds": f"{r['wall_seconds']:.2f}",
            }
        )
os.replace(tmp, os.path.join("docs", "tables-3-4-full.csv"))

total = sum(r["wall_seconds"] for r in rows)
BAND = {"A": 0.20, "B": 0.05}
outside = [r for r in rows if abs(r["ratio"] - 1) > BAND[r["series"]]]
lines = [
    "# Tables 3 and 4 of the paper, reproduced by `kpde sweep --paper-table`",
    "",
    f"{len(rows)} of the paper's {paper_entries} entries; summed wall time {total:.0f} s "
    f"({total / 60:.1f} min). dt = 0.05 eps. Written by `python3 benches/full_tables.py` "
    f"from the kept entries in {root}/series-{{a,b}}/entries/.",
    "",
    *([note, ""] if note else []),
    "| series | h | eps | linf_error | paper | ratio | wall s |",
    "|---|---|---|---|---|---|---|",
]
for r in rows:
    lines.append(
        f"| {r['series']} | 2^{r['nu_h']} | 2^{r['nu_eps']} | {r['linf_error']:.3e} | {r['paper']:.2e} "
        f"| {r['ratio']:.3f} | {r['wall_seconds']:.1f} |"
    )
lines.append("")
if outside:
    lines.append("Entries outside tests/paper_tables.rs's bands (A ±20 %, B ±5 %):")
    lines.append("")
    for r in outside:
        lines.append(f"- {r['series']} h = 2^{r['nu_h']}, eps = 2^{r['nu_eps']}: ratio {r['ratio']:.3f}")
else:
    lines.append("Every entry lies within tests/paper_tables.rs's bands (A ±20 %, B ±5 %).")
lines.append("")
tmp = os.path.join("docs", "tables-3-4-full.md.tmp")
with open(tmp, "w") as f:
    f.write("\n".join(lines))
os.replace(tmp, os.path.join("docs", "tables-3-4-full.md"))

print(f"{len(rows)} of {paper_entries} entries, summed wall time {total:.0f} s = {total / 60:.1f} min")
for series in "AB":
    s = [r for r in rows if r["series"] == series]
    if s:
        print(f"  series {series}: {len(s)} entries, {sum(r['wall_seconds'] for r in s):.0f} s")
for r in outside:
    print(f"  outside the band: {r['series']} h=2^{r['nu_h']} eps=2^{r['nu_eps']} ratio {r['ratio']:.3f}")
print("wrote docs/tables-3-4-full.csv and docs/tables-3-4-full.md")
