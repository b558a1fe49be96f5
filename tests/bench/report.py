"""docs/benchmarks.md from a results file of `make bench`, and the README's table of headline figures.

    python -m tests.bench.report bench-out/results.json --out docs/benchmarks.md [--readme README.md]

The page lists every figure of the file, grouped by the benchmark module that made it (read from
the figure's `command`), with the machine, the seeds that scored, the command that reruns it and
the papers' figure beside ours: a figure's own `paper` field, a `note` that names a paper, or the
PAPER table below. `--readme` rewrites the block between the README's headline markers. Figures
may come and go: a module without figures still gets its section, a headline figure the file does
not hold is left out, and an unknown module gets a section of its own.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from protocol.errors import UserError

# module -> (title, paper the figures stand beside, the seeds it scores as its code sets them)
SECTIONS: dict[str, tuple[str, str, str]] = {
    "bench_turntable": ("Turntable plant, 8 views at 1280x1024 (paper 004)", "004",
                        "scene seeds 0-9; the wrong-pose ICP runs on seeds 0-2"),
    "bench_demo": ("`phenorig demo` and the time of each analysis step", "004", "scene seeds 0-2"),
    "bench_row": ("Maize row, side view, wind 3 m/s (papers 001, 002)", "001/002",
                  "scene seeds 300-309 (methods and the keypoint network chosen on 100-122 and 200-219); "
                  "each figure's note names its seeds"),
    "bench_canopy": ("Wheat canopy, nadir (paper 000)", "000", "plot seeds 0-9; wind repeatability on plot 3"),
    "bench_canopy_look": ("Wheat canopy under a mild change of camera look", "000",
                          "plot seeds 500-504, as rendered and through hil_sim.appearance.MILD"),
    "bench_seedling": ("Rape seedlings, top view (paper 003)", "003",
                       "scene seeds 0-9; the shape classifiers on 200 simulated leaves per class"),
    "bench_shipped": ("The shipped simulated configurations, as a user runs them", "",
                      "scene seeds 7001-7003 (PHENORIG_BENCH_SHIPPED_SEEDS)"),
    "bench_stereo": ("Stereo matching: Middlebury and time per pair", "000",
                     "Middlebury cones, teddy, tsukuba and venus (left views); the rendered demo plant, seed 0"),
    "bench_binning": ("Binning at 1 m (paper 000)", "000", "canopy plot seeds 0-3 at 2560x2048"),
    "bench_calibration": ("Calibration from simulated chessboards", "000/004",
                          "10 board poses per seed, the worst of seeds 0-2 (PHENORIG_BENCH_SEEDS) and both cameras"),
    "bench_engine": ("Capture through the whole acquisition path", "", "renders of the demo plant"),
    "bench_recorder": ("The recorder alone, and recovery after kill -9", "", "renders of the demo plant"),
    "bench_logger": ("kill -9 of the logger during a session", "", "-"),
    "bench_autoexposure": ("Auto-exposure under a 10x light step and passing clouds", "000",
                           "one simulated light sequence"),
    "bench_analyze_workers": ("`phenorig analyze` on 1 and 2 worker processes", "", "scene seed 0 of each kind"),
    "bench_batch": ("`phenorig batch` of many logs", "", "8 copies of two turntable logs, scene seeds 0 and 1"),
    "bench_segment_real": ("Plant segmentation on real photographs (ROMI real_plant)", "",
                           "real views 0, 10, 20, 30, 40, 50 against hand-stroke GrabCut references"),
    "bench_romi": ("A real Arabidopsis (ROMI real_plant, 60 views) against its hand measurements", "",
                   "the real scan; synthetic scenes of its geometry, seeds 0-2"),
}

# figure name -> the papers' figure, for figures whose benchmark does not carry one
PAPER: dict[str, str] = {
    "turntable_leaf_area_mape": "003: 3.68 %",
    "romi_angle_mae_deg": "a constant guess: 26 deg",
    "romi_internode_mae_mm": "a constant guess: 5.2 mm",
    "turntable_plant_height_mape": "003: 6.18 %; 004: 8.1 %",
    "turntable_mean_tilt_angle_mae_deg": "000: 3.5-4 deg (lab)",
    "turntable_leaf_detection_recall": "004: 0.97",
    "turntable_leaf_detection_precision": "004: 0.89",
    "turntable_leaf_length_mae_m": "004: 6.6 mm",
    "turntable_leaf_width_mae_m": "004: 5.08 mm",
    "turntable_internode_distance_mae_m": "004: 10.92 mm",
    "turntable_internode_distance_paper_centres_mae_m": "004: 10.92 mm",
    "middlebury_cones_bad1_dense": "000's SGBM: 7.4 %; the optimised method it cites: 2.9 %",
    "middlebury_teddy_bad1_dense": "000's SGBM: 9.5 %; the optimised method it cites: 7.0 %",
    "stereo_1280x1024_s_per_pair": "000: 0.8 s",
    "calibration_rms_px": "000: 0.32 px (real board)",
    "calibration_40mm_rms_px": "000: 0.32 px (real board)",
    "ae_saturated_share_max": "000: keep under 3 %",
}

# The papers the "paper" column cites, by number
PAPERS: list[tuple[str, str]] = [
    ("000", "Imaging Wheat Canopy Through Stereo Vision: Overcoming the Challenges of the Laboratory to Field "
            "Transition for Morphological Features Extraction (winter wheat, nadir stereo, field)"),
    ("001", "Field-based Robotic Phenotyping of Sorghum Plant Architecture using Stereo Vision (Phenobot 1.0)"),
    ("002", "Xiang et al., Field-based robotic leaf angle detection and characterization of maize plants using "
            "stereo vision and deep convolutional neural networks, J. Field Robotics (doi 10.1002/rob.22166)"),
    ("003", "Xiong et al., A high-throughput stereo-imaging system for quantifying rape leaf traits during the "
            "seedling stage, Plant Methods 13:7, 2017 (doi 10.1186/s13007-017-0157-7)"),
    ("004", "Nguyen et al., Structured Light-Based 3D Reconstruction System for Plants, Sensors 15(8), 2015 "
            "(doi 10.3390/s150818587)"),
]

# The README's headline figures: (what, module, figure name)
HEADLINE: list[tuple[str, str, str]] = [
    ("turntable plant: leaf area MAPE", "bench_turntable", "turntable_leaf_area_mape"),
    ("turntable plant: plant height MAPE", "bench_turntable", "turntable_plant_height_mape"),
    ("turntable plant: mean tilt angle MAE", "bench_turntable", "turntable_mean_tilt_angle_mae_deg"),
    ("turntable plant: leaf detection recall", "bench_turntable", "turntable_leaf_detection_recall"),
    ("maize row: leaf keypoint recall (learned detector)", "bench_row", "row_keypoint_recall"),
    ("maize row: leaf keypoint precision (learned detector)", "bench_row", "row_keypoint_precision"),
    ("maize row: collar pixel error (learned detector)", "bench_row", "row_keypoint_pe_px_collar"),
    ("maize row: leaf angle MAE (learned detector)", "bench_row", "row_leaf_angle_mae_deg"),
    ("maize row: node height MAE (learned detector)", "bench_row", "row_node_height_mae_m"),
    ("maize row: plant height MAPE", "bench_row", "row_plant_height_mape"),
    ("wheat canopy: mean tilt angle MAE", "bench_canopy", "canopy_mean_tilt_angle_mae_deg"),
    ("wheat canopy: leaf area MAPE", "bench_canopy", "canopy_leaf_area_mape"),
    ("wheat canopy: leaf area MAPE under a mild change of look", "bench_canopy_look",
     "canopy_mild_look_look_leaf_area_mape"),
    ("seedlings: leaf area MAPE", "bench_seedling", "seedling_leaf_area_mape"),
    ("seedlings: shape class of the measured leaves (SVM)", "bench_seedling", "seedling_shape_class_accuracy"),
    ("real photographs (ROMI): plant pixel precision, default segmenter", "bench_segment_real",
     "segment_real_precision_hsv"),
    ("real photographs (ROMI): plant pixel recall, default segmenter", "bench_segment_real", "segment_real_recall_hsv"),
    ("real photographs (ROMI): plant pixel precision, canopy segmenter (SVM)", "bench_segment_real",
     "segment_real_precision_svm"),
    ("real photographs (ROMI): plant pixel recall, canopy segmenter (SVM)", "bench_segment_real",
     "segment_real_recall_svm"),
    ("real plant (ROMI scan): divergence angle MAE", "bench_romi", "romi_angle_mae_deg"),
    ("real plant (ROMI scan): internode MAE", "bench_romi", "romi_internode_mae_mm"),
    ("stereo, Middlebury cones: bad pixels > 1 px", "bench_stereo", "middlebury_cones_bad1_dense"),
    ("stereo, 1280x1024: time over the bare SGBM call", "bench_stereo", "stereo_1280x1024_overhead_over_bare_sgbm"),
    ("capture: highest rate recorded 60 s with no drop, two 1280x1024 Bayer cameras", "bench_engine",
     "capture_max_sustained_pairs_per_s"),
    ("capture: RGB frames recorded at 42 pairs/s offered", "bench_recorder", "capture_rgb8_sustained_pairs_per_s"),
    ("capture: RGB images dropped at 42 pairs/s offered", "bench_recorder", "capture_rgb8_drops"),
    ("logger killed: pairs older than 1 s lost", "bench_logger", "logger_kill9_pairs_lost_older_than_1s"),
]

README_START = "<!-- headline figures: made by python -m tests.bench.report; do not edit by hand -->"
README_END = "<!-- end of headline figures -->"
PAGE = "docs/benchmarks.md"
RESULTS = "docs/benchmarks.json"
_MODULE = re.compile(r"--only\s+(bench_\w+)")


class ReportError(UserError, ValueError):
    """A results file the report cannot read; the message names it."""


def load(path: Path) -> list[dict]:
    try:
        figures = json.loads(path.read_text())
    except OSError as e:
        raise ReportError(f"{path}: cannot read ({e.strerror or e})") from None
    except json.JSONDecodeError as e:
        raise ReportError(f"{path}: not JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(figures, list):
        raise ReportError(f"{path}: expected a list of figures, found {type(figures).__name__}")
    for i, f in enumerate(figures):
        if not isinstance(f, dict) or not isinstance(f.get("name"), str) or not isinstance(f.get("unit"), str):
            raise ReportError(f"{path}: figure {i + 1} has no name or unit")
        if not isinstance(f.get("value"), (int, float)) or isinstance(f.get("value"), bool):
            raise ReportError(f"{path}: figure {f['name']!r} has no numeric value")
    return figures


def module_of(fig: dict) -> str:
    m = _MODULE.search(str(fig.get("command", "")))
    return m.group(1) if m else "other"


def show(value: float, unit: str) -> tuple[str, str]:
    """(value, unit) as printed: metres under 0.1 m in mm, four significant digits."""
    if unit == "m" and abs(value) < 0.1:
        value, unit = 1000 * value, "mm"
    if value != value:  # NaN
        return "-", unit
    text = f"{value:.4g}"
    return (f"{value:.0f}" if "e" in text and abs(value) >= 1 else text), unit


def with_unit(value: float, unit: str) -> str:
    """A value with the first word of its unit: "2.28 %", "1.37x", "0.975"."""
    v, u = show(value, unit)
    u = u.split(" ")[0]
    return v if u in ("1", "") else (f"{v}x" if u == "x" else f"{v} {u}")


def paper_of(fig: dict, section_paper: str) -> str:
    paper = fig.get("paper")
    if isinstance(paper, (int, float)) and not isinstance(paper, bool):
        return f"{section_paper}: {with_unit(float(paper), fig['unit'])}".lstrip(": ")
    if isinstance(paper, str) and paper:
        return paper if paper.lower().startswith("paper") or not section_paper else f"{section_paper}: {paper}"
    note = fig.get("note")
    if isinstance(note, str) and note.lower().startswith("paper"):
        return note.split(" ", 1)[1] if " " in note else note
    return PAPER.get(fig["name"], "")


def note_of(fig: dict) -> str:
    note = fig.get("note")
    return "" if not isinstance(note, str) or note.lower().startswith("paper") else note


def seeds_of(module: str, figures: list[dict]) -> str:
    """The scored seeds: from the figures where they say (`seeds`, or `<x>_first_seed` and `<x>_seeds`)."""
    given = sorted({str(f["seeds"]) for f in figures if f.get("seeds") is not None})
    if given:
        return "; ".join(given)
    by = {f["name"]: f["value"] for f in figures}
    for name, first in by.items():
        if name.endswith("_first_seed") and name[: -len("first_seed")] + "seeds" in by:
            n = int(by[name[: -len("first_seed")] + "seeds"])
            return f"scene seeds {int(first)}-{int(first) + n - 1}"
    return SECTIONS.get(module, ("", "", "-"))[2]


def machine_text(m: dict) -> str:
    if not isinstance(m, dict):
        return "not recorded"
    return f"{m.get('cores', '?')} cores of \"{m.get('cpu', '?')}\", Python {m.get('python', '?')}"


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def grouped(figures: list[dict]) -> dict[str, list[dict]]:
    groups: dict[str, list[dict]] = {m: [] for m in SECTIONS}
    for f in figures:
        groups.setdefault(module_of(f), []).append(f)
    known = [m for m in SECTIONS]
    return {m: groups[m] for m in known + sorted(set(groups) - set(known))}


def page(figures: list[dict]) -> str:
    machines = []
    for f in figures:
        if f.get("machine") not in machines:
            machines.append(f.get("machine"))
    out = [
        "# Benchmarks",
        "",
        f"Made by `python -m tests.bench.report {RESULTS} --out {PAGE} --readme README.md` from",
        f"`{RESULTS}`, a copy of the figures file `make bench` writes (`bench-out/results.json`). Do not",
        "edit it by hand. Each section is one module of `tests/bench/`, with the command that reruns its",
        "figures. Accuracy is against the simulator's exact truth (Middlebury's ground truth for stereo) on",
        "seeds the methods were not tuned on. Times are wall clock on the machine below, which may have been",
        "doing other work at the same time.",
        "",
        "Machine: " + ("; ".join(machine_text(m) for m in machines) if machines else "no figures in this file") + ".",
        "",
    ]
    out += ["The papers, by the number the \"paper\" column gives:", ""]
    out += [f"- {number}: {title}" for number, title in PAPERS]
    out.append("")
    groups = grouped(figures)
    out += ["| benchmark | what | figures |", "|---|---|---|"]
    for module, figs in groups.items():
        title = SECTIONS.get(module, (module, "", ""))[0]
        out.append(f"| [{module}](#{module}) | {_cell(title)} | {len(figs)} |")
    for module, figs in groups.items():
        title, section_paper, _ = SECTIONS.get(module, (module, "", "-"))
        out += ["", f"## {module}", "", f"**{title}.**", ""]
        if not figs:
            out += ["No figures of this benchmark in this results file.",
                    f"Rerun: `.venv/bin/python -m tests.bench --only {module}`."]
            continue
        commands = sorted({str(f.get("command", "")) for f in figs})
        out.append(f"Seeds scored: {seeds_of(module, figs)}.")
        if len(machines) > 1:
            out.append("Machine: " + "; ".join(sorted({machine_text(f.get("machine")) for f in figs})) + ".")
        one = len(commands) == 1
        if one:
            out.append(f"Rerun: `{commands[0]}`.")
        out += ["", "| figure | ours | unit | paper | note |" + ("" if one else " command |"),
                "|---|---|---|---|---|" + ("" if one else "---|")]
        for f in figs:
            value, unit = show(float(f["value"]), f["unit"])
            row = f"| `{f['name']}` | {value} | {_cell(unit)} | {_cell(paper_of(f, section_paper))} | {_cell(note_of(f))} |"
            out.append(row + ("" if one else f" `{_cell(f.get('command', ''))}` |"))
    return "\n".join(out) + "\n"


SECOND_LOOK = "_second_look"  # the same figure on the simulator's second look (hil_sim/looks.py)


def headline(figures: list[dict]) -> str:
    """The README's table: each headline figure the file holds, beside its second-look figure where the benchmark
    scores one, linked to its benchmark."""
    by = {(module_of(f), f["name"]): f for f in figures}
    rows = ["| figure | ours | second look | paper | benchmark |", "|---|---|---|---|---|"]
    for what, module, name in HEADLINE:
        f = by.get((module, name))
        if f is None:
            continue
        second = by.get((module, name + SECOND_LOOK))
        second_cell = with_unit(float(second["value"]), second["unit"]) if second else "-"
        section_paper = SECTIONS.get(module, ("", "", ""))[1]
        rows.append(f"| {what} | **{with_unit(float(f['value']), f['unit'])}** | {second_cell} | "
                    f"{_cell(paper_of(f, section_paper)) or '-'} | [{module}]({PAGE}#{module}) |")
    return "\n".join([README_START, *rows, README_END])


def with_headline(readme: str, figures: list[dict]) -> str:
    start, end = readme.find(README_START), readme.find(README_END)
    if start < 0 or end < start:
        raise ReportError("README has no headline block (the two marker comments of tests/bench/report.py)")
    return readme[:start] + headline(figures) + readme[end + len(README_END):]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.bench.report", description=__doc__.split("\n")[0])
    ap.add_argument("results", type=Path, help="a results file of make bench (bench-out/results.json)")
    ap.add_argument("--out", type=Path, help="write the page here (default: print it)")
    ap.add_argument("--readme", type=Path, help="rewrite this README's headline block")
    args = ap.parse_args(argv)
    try:
        figures = load(args.results)
        text = page(figures)
        if args.readme:
            try:
                readme = args.readme.read_text()
            except OSError as e:
                raise ReportError(f"{args.readme}: cannot read ({e.strerror or e})") from None
            args.readme.write_text(with_headline(readme, figures))
    except ReportError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.out:
        args.out.write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
