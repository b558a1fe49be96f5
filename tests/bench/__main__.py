"""`make bench`: run every tests/bench/bench_*.py and write their figures to one JSON file.

Each module has `run() -> list[dict]` returning figures with `name`, `value`,
`unit` and the `command` that reproduces that figure alone; this runner adds
`machine` and writes the list. Benchmarks report numbers; they assert nothing.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path


def machine() -> dict:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cores": os.cpu_count(), "cpu": model, "python": platform.python_version()}


def main() -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.bench")
    ap.add_argument("--out", default="bench-out/results.json")
    ap.add_argument("--only", action="append", help="run only these modules (e.g. bench_demo)")
    args = ap.parse_args()
    here = Path(__file__).parent
    names = sorted(p.stem for p in here.glob("bench_*.py"))
    if args.only:
        names = [n for n in names if n in args.only]
    figures, mach = [], machine()
    for name in names:
        t0 = time.monotonic()
        print(f"== {name}", flush=True)
        for fig in importlib.import_module(f"tests.bench.{name}").run():
            fig = {**fig, "machine": mach}
            figures.append(fig)
            print(f"   {fig['name']:<44} {fig['value']:>12.6g} {fig['unit']}", flush=True)
        print(f"   ({time.monotonic() - t0:.0f} s)")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.only and out.exists():  # keep the other modules' figures
        keep = [f for f in json.loads(out.read_text()) if f["name"] not in {g["name"] for g in figures}]
        figures = keep + figures
    out.write_text(json.dumps(figures, indent=2) + "\n")
    print(f"wrote {len(figures)} figures to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
