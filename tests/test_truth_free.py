"""The measuring path reads no simulator topic: a log and its copy without /sim/* give the same traits.csv.

Each kind's small simulated log is analysed twice, as recorded and as a real
rig would have recorded it (tests/strip_sim.py); only the first has truth.csv.
"""

from pathlib import Path

from analysis.pipeline import analyze
from tests.strip_sim import strip_sim

CONFIGS = Path(__file__).resolve().parent.parent / "device" / "configs"


def scan(config: str, log: Path, **changes) -> Path:
    from device.rig import config as cfg_mod
    from device.rig import Rig
    from device.acquisition.scan import run_scan

    cfg = cfg_mod.load(CONFIGS / config).with_values(**changes)
    with Rig(cfg) as rig:
        run_scan(rig, log)
    return log


def analysed_twice(tmp_path: Path, log: Path) -> tuple[Path, Path]:
    bare = tmp_path / "rig.mcap"
    dropped = strip_sim(log, bare)
    assert any(t.endswith("/labels") for t in dropped)  # the copy really lost the per-pixel truth
    a, b = tmp_path / "with_sim", tmp_path / "without_sim"
    analyze(log, a, rrd=False, workers=1)
    analyze(bare, b, rrd=False, workers=1)
    assert (a / "truth.csv").is_file() and not (b / "truth.csv").exists()
    return a, b


def same_traits(a: Path, b: Path) -> list[str]:
    ta, tb = (a / "traits.csv").read_text(), (b / "traits.csv").read_text()
    assert ta == tb
    return ta.splitlines()


def test_turntable_traits_without_sim_topics(tmp_path):
    log = scan("sim.toml", tmp_path / "tt.mcap", sim={"seed": 3, "width": 320, "height": 256},
               plan={"views": 2, "step_deg": 180.0})
    lines = same_traits(*analysed_twice(tmp_path, log))
    assert any(line.startswith("plant,leaf_count,") for line in lines)


def test_canopy_traits_without_sim_topics(tmp_path):
    log = scan("sim-canopy.toml", tmp_path / "c.mcap", sim={"seed": 2, "width": 320, "height": 256},
               plan={"pairs": 2})
    lines = same_traits(*analysed_twice(tmp_path, log))
    assert any(",leaf_area," in line for line in lines)


def test_seedling_traits_without_sim_topics(tmp_path):
    log = scan("sim-seedling.toml", tmp_path / "s.mcap", sim={"seed": 1, "width": 640, "height": 512})
    lines = same_traits(*analysed_twice(tmp_path, log))
    assert any("/leaf_00,leaf_area," in line for line in lines)
