"""The rig computer's install: `phenorig[rig]` is all a real-device rig imports, and it resolves for aarch64."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tomllib
import urllib.request
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from tests.test_cli import assert_one_line_error

ROOT = Path(__file__).resolve().parents[1]

REAL_RIG = """
[cameras]
backend = "aravis"
[cameras.left]
serial = "L1"
[cameras.right]
serial = "R1"
[trigger]
backend = "serial"
port = "/dev/ttyACM0"
[turntable]
backend = "serial"
port = "/dev/ttyUSB0"
[relay]
backend = "hid"
serial = "PHNR1"
[odometry]
backend = "can"
[light_sensor]
backend = "i2c"
[usb]
backend = "libusb"
devices = [{ name = "hub", vid = 0x2109, pid = 0x2817 }]
"""

# Loads a real-device configuration and imports every module the logger, `scan` and `doctor` run on it
# (opening nothing), then prints the top-level modules they imported.
PROBE = """
import json, sys
before = set(sys.modules)
from device import logger, rig
from device.acquisition import scan
from device.rig import config, devices, doctor
from device.cameras import aravis, uvc
from device.drivers import can_odometry, grbl_turntable, hid_relay, software_trigger, trigger_controller
from device.drivers import usb_inventory, veml7700
cfg = config.load(sys.argv[1])
assert not cfg.uses_sim()
links = [devices.link_of(cfg, p) for p in devices.configured_parts(cfg)]
print(json.dumps(sorted({m.split(".")[0] for m in set(sys.modules) - before})))
"""


# The commands of the base install: the command line itself and the log tools.
BASE_PROBE = """
import json, sys
before = set(sys.modules)
import host.cli, device.logtools
print(json.dumps(sorted({m.split(".")[0] for m in set(sys.modules) - before})))
"""


def _imported(probe: str, *args: str) -> set[str]:
    proc = subprocess.run([sys.executable, "-c", probe, *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return set(json.loads(proc.stdout))


def _imported_by_a_real_rig(tmp_path) -> set[str]:
    path = tmp_path / "real.toml"
    path.write_text(REAL_RIG)
    return _imported(PROBE, str(path))


def _not_installed_by(imported: set[str], installed: set[str]) -> dict:
    providers = metadata.packages_distributions()
    ours = {"device", "host", "protocol", "analysis", "hil_sim", "tests"}
    return {m: providers[m] for m in imported - ours if m in providers
            and not {d.lower().replace("_", "-") for d in providers[m]} & installed}


def _closure(requirements: list[str], extras: set[str]) -> set[str]:
    """The installed distributions these requirements pull in (with `extras` of phenorig itself)."""
    seen: set[str] = set()
    todo = [(Requirement(r), "") for r in requirements]
    while todo:
        req, extra = todo.pop()
        if req.marker and not req.marker.evaluate({"extra": extra}):
            continue
        name = req.name.lower().replace("_", "-")
        if name == "phenorig":
            todo += [(Requirement(r), e) for e in req.extras for r in _extra(e)]
            continue
        if name in seen:
            continue
        seen.add(name)
        try:
            requires = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue
        for r in requires:
            for e in [""] + sorted(req.extras):
                todo.append((Requirement(r), e))
    return seen


def _project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _extra(name: str) -> list[str]:
    return _project()["optional-dependencies"][name]


def test_a_real_device_rig_never_imports_the_simulator(tmp_path):
    imported = _imported_by_a_real_rig(tmp_path)
    assert "device" in imported and "serial" in imported  # the probe did load the rig's drivers
    assert not imported & {"hil_sim", "embreex", "scipy", "matplotlib", "analysis", "sklearn", "rerun", "distributed"}


def test_everything_a_real_device_rig_imports_comes_with_phenorig_rig(tmp_path):
    imported = _imported_by_a_real_rig(tmp_path)
    outside = _not_installed_by(imported, _closure(_project()["dependencies"] + _extra("rig"), set()))
    assert not outside, f"imported by a real rig but not installed by phenorig[rig]: {outside}"


def test_the_command_line_and_the_log_tools_need_only_the_base_install():
    imported = _imported(BASE_PROBE)
    assert "mcap" in imported  # the probe did load the log tools
    outside = _not_installed_by(imported, _closure(_project()["dependencies"], set()))
    assert not outside, f"imported by `phenorig info` / `recover` but not in the base install: {outside}"


def test_each_optional_module_is_named_with_the_extra_that_installs_it():
    from host.cli import EXTRA_OF_MODULE

    providers = metadata.packages_distributions()
    for module, extra in EXTRA_OF_MODULE.items():
        dists = {d.lower().replace("_", "-") for d in providers[module]}
        assert dists & _closure(_extra(extra), set()), f"{module} ({dists}) is not installed by [{extra}]"
        assert not dists & _closure(_project()["dependencies"], set()), f"{module} is in the base install"


def test_the_rig_extra_leaves_out_the_simulator_and_the_analysis():
    installed = _closure(_project()["dependencies"] + _extra("rig"), set())
    assert not installed & {"embreex", "scipy", "matplotlib", "scikit-learn", "rerun-sdk", "dask", "distributed"}
    assert {"embreex", "scipy", "pyserial"} <= _closure(_extra("sim"), set())
    assert {"embreex", "dask", "scikit-learn", "aiohttp", "pyserial"} <= _closure(_extra("all"), set())


def test_a_command_without_its_extra_names_the_extra_to_install():
    code = ("import sys; sys.modules['embreex'] = None; from host.cli import main; "
            "sys.exit(main(['doctor', '--config', 'device/configs/sim.toml']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert_one_line_error(proc, "doctor", "[sim]", "embreex", "pip install 'phenorig[sim]'")


def _index_url() -> str:
    proc = subprocess.run([sys.executable, "-m", "pip", "config", "get", "global.index-url"],
                          capture_output=True, text=True)
    return proc.stdout.strip() if proc.returncode == 0 and proc.stdout.strip() else "https://pypi.org/simple/"


def _reachable(url: str) -> str | None:
    try:
        urllib.request.urlopen(url.rstrip("/") + "/pip/", timeout=10).close()
        return None
    except OSError as e:
        return f"the package index {url} cannot be reached ({e})"


@pytest.mark.slow
def test_the_rig_extra_resolves_to_wheels_for_aarch64(tmp_path):
    why = _reachable(_index_url())
    if why:
        pytest.skip(why)
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for pkg in ("device", "host", "analysis", "protocol", "hil_sim"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]
    built = subprocess.run([*pip, "wheel", "--no-deps", "-q", str(src), "-w", str(tmp_path / "wheel")],
                           capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr
    (wheel,) = (tmp_path / "wheel").glob("phenorig-*.whl")
    got = subprocess.run([*pip, "download", "-q", "--platform", "manylinux2014_aarch64", "--only-binary=:all:",
                          "--python-version", "3.11", "--implementation", "cp", "--dest", str(tmp_path / "dl"),
                          f"{wheel}[rig]"], capture_output=True, text=True, timeout=600)
    assert got.returncode == 0, got.stderr
    files = [p.name for p in (tmp_path / "dl").iterdir()]
    assert all(f.endswith(".whl") for f in files), files
    names = {f.split("-")[0].lower().replace("_", "-") for f in files}
    assert {"hidapi", "python-can", "cantools", "pyserial", "smbus2", "numpy"} <= names
    assert "embreex" not in names
    binary = [f for f in files if not f.endswith("-none-any.whl") and "py2.py3-none-any" not in f]
    assert binary and all("aarch64" in f for f in binary), binary
