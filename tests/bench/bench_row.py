"""Row analysis (papers 001 and 002) on simulated side-view field passes: error per trait against the truth
at each pair's instant, over several scene seeds, beside the papers' figures; time per step.

Each seed is a full `phenorig scan --config device/configs/sim-field.toml` (12 pairs, 1280x1024, 0.2 m apart
at 1.5 m/s, wind 3 m/s, a background row) with that seed, then `phenorig analyze`. Environment knobs:
PHENORIG_BENCH_ROW_SEEDS (how many seeds, default 10), PHENORIG_BENCH_ROW_SEED0 (the first seed, default 300: the
scored seeds are 300-309, which no choice of method or setting looked at; they are chosen, and the keypoint network
trained, on the tuning seeds 100-122 and 200-219), PHENORIG_BENCH_ROW_SIZE (default 1280x1024). Leaves are measured with the learned keypoint detector (the default);
the geometric detector's figures carry the suffix ``_geometric``, the annotation oracle's (the simulator's keypoints:
the 3D stage's upper bound) ``_oracle``.
The pairs' instants come from the trigger's wall clock, so the truth (and the figures) move a little between runs
of the same code: compare variants of the analysis on the same recorded logs. PHENORIG_BENCH_ROW_LOGS=DIR keeps each
seed's log as DIR/seed_<n>.mcap and analyses a log already there again instead of scanning anew (the scan time is
then not reported).
The headline figures again on passes in the second look (hil_sim/looks.py: broader, deeper-V blades that are
yellow-green, blue-green or purple-veined, sand / peat / gravel / mulch soil, a warm white balance, another gamma, blur, noise and a
brighter right camera) carry ``_second_look`` (before a source's suffix): PHENORIG_BENCH_ROW_SECOND_LOOK_SEEDS of
seeds 330.. (default 3).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CMD = ".venv/bin/python -m tests.bench --only bench_row"

# Paper figures the errors stand beside (papers-notes): 002 leaf angle MAE < 5 deg, node height MAE < 3.5 cm;
# 001 stem diameter MAE 1.64 mm; 001 gives only correlations (R) for height, width, hull volume and surface area.
PAPER = {"leaf_angle": "paper 002: MAE < 5 deg", "node_height": "paper 002: MAE < 3.5 cm",
         "stem_diameter": "paper 001: MAE 1.64 mm", "plant_height": "paper 001: R 0.97-0.98 (plot means)",
         "plant_width": "paper 001: correlation only", "convex_hull_volume": "paper 001: correlation only",
         "surface_area": "paper 001: R 0.66-0.82 (plot means)"}


def fig(name, value, unit, command=CMD, note=None) -> dict:
    d = {"name": name, "value": float(value), "unit": unit, "command": command}
    if note:
        d["note"] = note
    return d


def scan_and_analyze(seed: int, width: int, height: int, out: Path, log: Path | None = None):
    """(result, (pairs, drops), scan s or NaN when ``log`` already existed, analysis s, height sway, keypoint
    scores, {"_geometric": (result, keypoint scores), "_oracle": (...)} of the other keypoint sources)."""
    from analysis.row import truth as row_truth
    from analysis.logread import LogReader
    from analysis.pipeline import analyze
    from analysis.row.analyze import read_pass_records
    from device.rig import config
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    log = log or out / "field.mcap"
    t0 = time.monotonic()
    scan_s = float("nan")
    if not log.exists():
        # The simulated vehicle waits at the row's start until the distance pass begins (device/rig/sim_rig.py), so
        # the config's 12 plants (2.2 m of row) fill the 12 pairs' 2.4 m.
        cfg = config.load(config.builtin("sim-field")).with_values(sim={"seed": seed, "width": width, "height": height})
        with Rig(cfg) as rig:
            run_scan(rig, out / "field.mcap")
        if log != out / "field.mcap":
            shutil.move(out / "field.mcap", log)  # DIR may be on another file system
        scan_s = time.monotonic() - t0
    records, _ = read_pass_records(log)
    drops = sum(1 for r in records.values() if r.get("dropped"))
    t1 = time.monotonic()
    result = analyze(log, out / "analysis", rrd=False)
    analysis_s = time.monotonic() - t1
    calibration = LogReader(log).info().calibration
    annotated = row_truth.annotated_leaves(log, calibration)  # read once, scored against every source

    def scores(r):  # of the triplets the source gave, and of those a leaf was measured from
        given = {p.sequence: list(p.triplets) for p in r.pair_results}
        measured = {p.sequence: [lf.triplet for lf in p.leaves if lf.triplet is not None] for p in r.pair_results}
        return {"detected": row_truth.keypoint_scores(annotated, given),
                "measured": row_truth.keypoint_scores(annotated, measured)}

    keypoints = scores(result)
    others = {}  # the geometric detector and the oracle on the same log: the 3D stage's upper bound
    for suffix, source in (("_geometric", "geometric"), ("_oracle", "annotations")):
        r = analyze(log, out / source, rrd=False, settings_values={"row": {"keypoints": source}})
        others[suffix] = (r, scores(r))
    return result, (len(records) - drops, drops), scan_s, analysis_s, height_sway(log), keypoints, others


def keypoint_figures(tally: dict, scored: str, suffix: str = "") -> list[dict]:
    """Paper 002's keypoint figures of one source: recall and precision of its triplets against the annotated
    leaves visible in the left image (a detection is a leaf when its C lies within 15 px of the annotation's),
    the mean pixel error of C, M and S over the matched ones; and the same recall and precision of the triplets a
    leaf was measured from (the 3D stage drops a triplet whose midrib or stem line does not fit)."""
    out = []
    for stage, name in (("detected", "row_keypoint"), ("measured", "row_measured_leaf")):
        counts, pe = tally.get(stage, ({}, []))
        what = ("the source's triplets" if stage == "detected" else "the triplets a leaf was measured from")
        note = f"{what}, against the visible annotated leaves; {scored}"
        out += [fig(f"{name}_recall{suffix}", counts.get("matched", 0) / max(counts.get("annotated", 0), 1), "1",
                    note=f"paper 002: 279 of 282; {note}"),
                fig(f"{name}_precision{suffix}", counts.get("matched", 0) / max(counts.get("detections", 0), 1), "1",
                    note=f"paper 002: no false detection; {note}")]
        if stage == "detected" and suffix != "_oracle":
            total = sum(m for m, _ in pe)
            for i, (part, paper) in enumerate((("collar", 6.55), ("midrib", 10.41), ("stem", 5.52))):
                value = sum(m * e[i] for m, e in pe if m) / total if total else float("nan")
                out.append(fig(f"row_keypoint_pe_px_{part}{suffix}", value, "px",
                               note=f"paper 002 Table 2: {paper} px; {scored}"))
    return out


def add_scores(tally: dict, scores: dict) -> None:
    """Sums one seed's ``keypoint_scores`` per stage into ``tally``: stage -> (counts, [(matched, pe_px)])."""
    for stage, sc in scores.items():
        counts, pe = tally.setdefault(stage, ({}, []))
        for k in ("detections", "annotated", "matched"):
            counts[k] = counts.get(k, 0) + sc[k]
        pe.append((sc["matched"], sc["pe_px"]))


def height_sway(path: Path, seen_m: float = 0.5) -> list[float]:
    """Per front-row plant, the mean absolute deviation of its TRUE height over the pairs that see it (within
    seen_m of the head along the row), relative to its mean: the wind moves the top between pairs, so a height
    combined over pairs differs from the truth at one pair's instant by about this much even when exact."""
    from analysis.row.analyze import read_pass_records

    _, truths = read_pass_records(path)
    by: dict[int, list[float]] = {}
    for pt in truths.values():
        for p in pt["plants"]:
            if abs(p["position"][0] - pt["travel_m"]) <= seen_m:
                by.setdefault(p["plant_id"], []).append(p["plant_height"])
    return [float(np.mean(np.abs(np.array(h) - np.mean(h))) / np.mean(h)) for h in by.values() if len(h) > 1]


def second_look() -> list[dict]:
    """The headline figures again on passes recorded in the second look (hil_sim/looks.py, ``[sim] look =
    "second"``), named ``*_second_look``: seeds 330.. (PHENORIG_BENCH_ROW_SECOND_LOOK_SEEDS of them, default 3; 0
    skips them), at PHENORIG_BENCH_ROW_SIZE like the main passes; nothing was chosen on them."""
    from analysis.logread import LogError
    from device.acquisition.scan import run_scan
    from device.rig import Rig, config

    n = int(os.environ.get("PHENORIG_BENCH_ROW_SECOND_LOOK_SEEDS", "3"))
    width, height = (int(v) for v in os.environ.get("PHENORIG_BENCH_ROW_SIZE", "1280x1024").split("x"))
    seeds = range(330, 330 + n)
    errs: dict[str, dict[str, list]] = {"": {}, "_geometric": {}, "_oracle": {}}
    tally: dict[str, dict] = {"": {}, "_geometric": {}, "_oracle": {}}
    not_measured = 0
    for seed in seeds:
        with tempfile.TemporaryDirectory() as d:
            cfg = config.load(config.builtin("sim-field")).with_values(
                sim={"seed": seed, "width": width, "height": height, "look": "second"})
            with Rig(cfg) as rig:
                run_scan(rig, Path(d) / "second.mcap")
            try:
                result, _, _, _, _, kp, others = scan_and_analyze(seed, width, height, Path(d),
                                                                  Path(d) / "second.mcap")
            except LogError as e:  # a pass the analysis cannot measure at all is counted, not fatal
                print(f"   seed {seed}: not measured: {e}", file=sys.stderr)
                not_measured += 1
                continue
        for suffix, (r, sc) in {"": (result, kp), **others}.items():
            for row in r.truth_rows:
                errs[suffix].setdefault(row["trait"], []).append((row["measured"], row["truth"]))
            add_scores(tally[suffix], sc)
    if not n:
        return []
    scored = f"second look (hil_sim/looks.py), seeds {seeds[0]}-{seeds[-1]} at {width}x{height}"
    figs = [fig("row_passes_not_measured", not_measured, "passes",
                note=f"{scored}: passes whose analysis found no plant (out of {n})")]
    for suffix in errs:
        figs += keypoint_figures(tally[suffix], scored, suffix)
        for trait, mt in sorted(errs[suffix].items()):
            m, t = np.array(mt).T
            if trait == "leaf_angle":
                figs.append(fig(f"row_leaf_angle_mae_deg{suffix}", np.abs(m - t).mean(), "deg", note=scored))
                figs.append(fig(f"row_leaf_angle_bias_deg{suffix}", (m - t).mean(), "deg", note=scored))
            elif trait in ("node_height", "stem_diameter"):
                figs.append(fig(f"row_{trait}_mae_m{suffix}", np.abs(m - t).mean(), "m", note=scored))
            if trait != "leaf_angle":
                figs.append(fig(f"row_{trait}_mape{suffix}", 100 * np.mean(np.abs(m - t) / np.abs(t)), "%",
                                note=scored))
            figs.append(fig(f"row_{trait}_samples{suffix}", len(m), "1", note=scored))
    for f in figs:
        base, sep, rest = f["name"].partition("_geometric") if "_geometric" in f["name"] else \
            f["name"].partition("_oracle")
        f["name"] = f"{base}_second_look{sep}{rest}"
    return figs


def run() -> list[dict]:
    seed0 = int(os.environ.get("PHENORIG_BENCH_ROW_SEED0", "300"))
    seeds = range(seed0, seed0 + int(os.environ.get("PHENORIG_BENCH_ROW_SEEDS", "10")))
    width, height = (int(v) for v in os.environ.get("PHENORIG_BENCH_ROW_SIZE", "1280x1024").split("x"))
    errs: dict[str, list[float]] = {}
    steps: dict[str, list[float]] = {}
    scan_s, analysis_s, plants, leaves, pairs, drops, sway, chosen = [], [], [], [], [], [], [], []
    tally: dict = {}
    other_errs: dict[str, dict[str, list]] = {"_geometric": {}, "_oracle": {}}
    other_tally: dict[str, dict] = {"_geometric": {}, "_oracle": {}}
    keep = os.environ.get("PHENORIG_BENCH_ROW_LOGS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
    for seed in seeds:
        with tempfile.TemporaryDirectory() as d:
            log = Path(keep) / f"seed_{seed}.mcap" if keep else None
            result, (n_pairs, n_drops), ts, ta, sway_seed, kp, others = scan_and_analyze(seed, width, height,
                                                                                          Path(d), log)
        add_scores(tally, kp)
        for suffix, (other, other_scores) in others.items():
            for r in other.truth_rows:
                other_errs[suffix].setdefault(r["trait"], []).append((r["measured"], r["truth"]))
            add_scores(other_tally[suffix], other_scores)
        sway.extend(sway_seed)
        at_chosen = result.diagnostics.get("plant_height_truth_at_chosen_pair", {})
        chosen.extend((t.value, at_chosen[t.sample]) for t in result.traits
                      if t.trait == "plant_height" and t.sample in at_chosen)
        pairs.append(n_pairs)
        drops.append(n_drops)
        scan_s.append(ts)
        analysis_s.append(ta)
        for r in result.truth_rows:
            errs.setdefault(r["trait"], []).append((r["measured"], r["truth"]))
        plants.append(sum(1 for t in result.traits if t.trait == "plant_height"))
        leaves.append(sum(1 for t in result.traits if t.trait == "leaf_angle"))
        for k, v in result.timings.items():
            steps.setdefault(k, []).extend(v)
    n = len(scan_s)
    scored = f"seeds {seed0}-{seed0 + n - 1}"
    figs = keypoint_figures(tally, scored)
    for suffix, what in (("_geometric", "the geometric detector"), ("_oracle", "annotation keypoints (the oracle)")):
        figs += keypoint_figures(other_tally[suffix], scored, suffix)
        for trait, mt in sorted(other_errs[suffix].items()):
            m, t = np.array(mt).T
            if trait == "leaf_angle":
                figs.append(fig(f"row_leaf_angle_mae_deg{suffix}", np.abs(m - t).mean(), "deg", note=f"{what}; {scored}"))
                figs.append(fig(f"row_leaf_angle_bias_deg{suffix}", (m - t).mean(), "deg"))
            elif trait == "node_height":
                figs.append(fig(f"row_node_height_mae_m{suffix}", np.abs(m - t).mean(), "m", note=f"{what}; {scored}"))
            elif trait == "plant_height":
                figs.append(fig(f"row_plant_height_mape{suffix}", 100 * np.mean(np.abs(m - t) / np.abs(t)), "%",
                                note=f"{what}; {scored}"))
    for trait, mt in sorted(errs.items()):
        m, t = np.array(mt).T
        e = m - t
        if trait == "leaf_angle":
            figs.append(fig("row_leaf_angle_mae_deg", np.abs(e).mean(), "deg",
                            note=f"{PAPER[trait]}; the learned keypoint detector; {scored}"))
            figs.append(fig("row_leaf_angle_bias_deg", e.mean(), "deg"))
        elif trait in ("node_height", "stem_diameter"):
            figs.append(fig(f"row_{trait}_mae_m", np.abs(e).mean(), "m", note=f"{PAPER[trait]}; {scored}"))
            figs.append(fig(f"row_{trait}_bias_m", e.mean(), "m"))
        if trait not in ("leaf_angle",):
            figs.append(fig(f"row_{trait}_mape", 100 * np.mean(np.abs(e) / np.abs(t)), "%",
                            note=f"{PAPER.get(trait) or 'simulator truth'}; {scored}"))
            figs.append(fig(f"row_{trait}_bias_pct", 100 * np.mean(e / np.abs(t)), "%"))
        if len(m) > 2:
            figs.append(fig(f"row_{trait}_pearson_r", np.corrcoef(m, t)[0, 1], "1"))
        figs.append(fig(f"row_{trait}_samples", len(m), "1", note=f"over {n} seeds"))
    if chosen:
        m, t = np.array(chosen).T
        figs.append(fig("row_plant_height_mape_vs_chosen_pair", 100 * np.mean(np.abs(m - t) / t), "%",
                        note="against the truth at the pair the plant's other traits come from, not the pair its "
                             "height came from"))
    figs.append(fig("row_plant_height_sway_pct", 100 * np.mean(sway), "%",
                    note="true height's mean abs deviation over the pairs that see a plant (wind): the floor of a "
                         "height combined over pairs against the truth at one pair's instant"))
    figs += [fig("row_seeds", n, "1"),
             fig("row_first_seed", seed0, "1",
                 note=f"{scored} scored; methods and the keypoint network chosen on 100-122 and 200-219"),
             fig("row_pairs_per_pass", np.mean(pairs), "1", note="of 12 triggered"),
             fig("row_drops_per_pass", np.mean(drops), "1", note="pairs the simulated cameras did not deliver in time"),
             fig("row_plants_per_pass", np.mean(plants), "1"),
             fig("row_leaves_per_pass", np.mean(leaves), "1"),
             *([fig("row_scan_s_per_pass", np.nanmedian(scan_s), "s", note=f"12 pairs at {width}x{height}, simulator")]
               if np.isfinite(scan_s).any() else []),
             fig("row_analysis_s_per_pass", np.median(analysis_s), "s", note=f"12 pairs at {width}x{height}")]
    for k, v in steps.items():
        figs.append(fig(f"row_{k}_s_per_pair" if k != "select" else "row_select_s_per_pass", np.median(v), "s"))
    return figs + second_look()
