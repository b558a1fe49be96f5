"""`phenorig demo`: the whole path on the built-in simulated rig.

A turntable scan of a simulated plant through the real drivers and their
twins into `DIR/scan.mcap`, then `phenorig analyze` of that log into DIR,
and the measured traits printed beside the simulator's truth.
"""

from __future__ import annotations

import time
from pathlib import Path

from protocol.errors import UserError


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size must look like 1280x1024, got {text!r}") from None
    return w, h


def run_demo(out: str | Path, seed: int = 0, views: int | None = None, size: tuple[int, int] | None = None,
             rrd: bool = True, echo=print):
    from analysis.pipeline import analyze
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    from analysis.pipeline import OUTPUT_FILES
    from protocol.outpath import check_output

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in ("scan.mcap", *OUTPUT_FILES):  # the demo's own files are replaced; a FIFO or device never
        check_output(out / name, force=True)
    changes: dict = {"sim": {"seed": seed}}
    if views is not None:
        changes["plan"] = {"views": views, "step_deg": 360.0 / views if views > 1 else 45.0}
    if size is not None:
        changes["sim"].update(width=size[0], height=size[1])
    cfg = config.load(config.builtin("sim")).with_values(**changes)
    log = out / "scan.mcap"
    t0 = time.monotonic()
    echo(f"scanning the simulated plant (seed {seed}, {cfg['plan']['views']} views, "
         f"{cfg['sim']['width']}x{cfg['sim']['height']}) ...")
    with Rig(cfg) as rig:
        scan = run_scan(rig, log, progress=lambda i, n, a, ok: echo(
            f"  view {i}/{n}: turntable at {a:6.1f} deg, pair {'recorded' if ok else 'DROPPED'}"))
    echo(f"wrote {log} ({log.stat().st_size / 1e6:.1f} MB): {scan.pairs} pairs, {scan.drops} drops, "
         f"{scan.seconds:.1f} s")
    echo("analysing ...")
    result = analyze(log, out, rrd=rrd)
    echo("")
    echo(f"{'trait':<22}{'measured':>12}{'truth':>12}{'error':>10}")
    for r in result.truth_rows:
        if r.get("sample", "plant") != "plant":
            continue  # per-leaf and per-internode rows are in truth.csv
        unit = next(t.unit for t in result.traits if t.trait == r["trait"] and t.sample == r.get("sample", "plant"))
        err = (f"{r['measured'] - r['truth']:+.1f} deg" if unit == "deg" else
               f"{100 * (r['measured'] - r['truth']) / r['truth']:+.1f} %")
        echo(f"{r['trait'] + ' (' + unit + ')':<22}{r['measured']:>12.4g}{r['truth']:>12.4g}{err:>10}")
    det = result.diagnostics.get("leaf_detection")
    if det:
        echo(f"leaves matched to the true leaves: {det['matched']} of {det['true_leaves']} true, "
             f"{det['measured_leaves']} measured (recall {det['recall']:.2f}, precision {det['precision']:.2f}); "
             f"per leaf and internode in truth.csv")
    echo("")
    written = [log, out / "traits.csv", out / "truth.csv", out / "cloud.ply"] + ([out / "analysis.rrd"] if rrd else [])
    echo("wrote " + ", ".join(str(p) for p in written))
    echo(f"total {time.monotonic() - t0:.1f} s")
    return scan, result


def main(args) -> int:
    size = parse_size(args.size) if args.size else None
    scan, _ = run_demo(args.out, seed=args.seed, views=args.views, size=size)
    return 0 if scan.drops == 0 else 1
