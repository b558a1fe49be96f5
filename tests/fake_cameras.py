"""Two real GigE Vision cameras for the Aravis driver tests: `arv-fake-gv-camera-0.8` processes.

PHNR-L listens on 127.0.0.1 and PHNR-R on 127.0.0.2, so the driver talks GVCP
and GVSP over UDP to separate processes, as on the rig, and a camera can be
killed (link lost) and started again. What the fixtures need, and how to get it,
is checked first; anything missing skips the tests with that reason.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest

FAKE_CAMERA_BIN = "arv-fake-gv-camera-0.8"
CAMERAS = {"PHNR-L": "127.0.0.1", "PHNR-R": "127.0.0.2"}  # serial -> listening address
HOW_TO_GET = "run as root: .ci/system-deps.sh"


def missing_requirements() -> list[str]:
    """What is missing to run the fake cameras, each with how to get it; empty when all is there."""
    missing = []
    if shutil.which(FAKE_CAMERA_BIN) is None:
        missing.append(f"{FAKE_CAMERA_BIN} not found (Debian package aravis-tools)")
    try:
        import gi

        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis  # noqa: F401
    except (ImportError, ValueError) as e:
        missing.append(f"Aravis Python bindings ({e}): "
                       "apt-get install gir1.2-aravis-0.8 and pip install 'PyGObject<3.51'")
    if shutil.which("ip") is None:
        missing.append("the ip command (Debian package iproute2), to check for 127.0.0.2 on lo")
    else:
        out = subprocess.run(["ip", "-o", "-4", "addr", "show", "dev", "lo"], capture_output=True, text=True,
                             check=False).stdout
        if " 127.0.0.2/" not in out:
            missing.append("127.0.0.2 is not an address of lo (ip addr add 127.0.0.2/8 dev lo)")
    return missing


def skip_unless_fake_cameras_can_run() -> None:
    missing = missing_requirements()
    if missing:
        pytest.skip(f"fake GigE Vision cameras cannot run: {'; '.join(missing)}; {HOW_TO_GET}")


def _die_with_parent() -> list[str]:
    """A command prefix that has the camera get SIGTERM when the test process dies (util-linux setpriv),
    so a crashed or interrupted run leaves no camera behind to clash with the next one."""
    return ["setpriv", "--pdeathsig", "TERM"] if shutil.which("setpriv") else []


class FakeCamera:
    """One arv-fake-gv-camera-0.8 process; its output goes to a log file named by the serial."""

    def __init__(self, serial: str, address: str, log_dir: Path):
        self.serial, self.address = serial, address
        self.log_path = Path(log_dir) / f"{serial}.log"
        self.process: subprocess.Popen | None = None
        self.extra_args: tuple[str, ...] = ()

    def start(self, *extra_args: str) -> None:
        """extra_args go to the fake camera, e.g. ("-r", "100") to lose 10 % of the stream packets."""
        self.extra_args = extra_args
        command = [*_die_with_parent(), FAKE_CAMERA_BIN, "-i", self.address, "-s", self.serial, *extra_args]
        with open(self.log_path, "ab") as log:
            self.process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def kill(self) -> None:
        """SIGKILL: the camera vanishes without a word, as when a cable is pulled."""
        if self.process is not None:
            self.process.kill()
            self.process.wait(timeout=5)

    def stop(self) -> None:
        if self.running:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)

    def log_tail(self) -> str:
        return self.log_path.read_text(errors="replace")[-500:] if self.log_path.exists() else ""


class FakeCameraPair:
    """PHNR-L and PHNR-R, started together and found by discovery before any test uses them."""

    def __init__(self, log_dir: Path):
        self.cameras = {serial: FakeCamera(serial, address, log_dir) for serial, address in CAMERAS.items()}

    def start(self) -> None:
        for cam in self.cameras.values():
            cam.start()
        self.wait_discovered(list(self.cameras))

    def wait_discovered(self, serials: list[str], timeout_s: float = 10.0) -> None:
        """Until discovery lists every serial at its address; a camera process that exits fails at once."""
        from device.cameras.aravis import discover

        deadline = time.monotonic() + timeout_s
        while True:
            for serial in serials:
                cam = self.cameras[serial]
                if not cam.running:
                    raise RuntimeError(f"{FAKE_CAMERA_BIN} {serial} on {cam.address} exited: {cam.log_tail()!r}")
            seen = {d["serial"]: d["address"] for d in discover()}
            if all(seen.get(s) == self.cameras[s].address for s in serials):
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"fake cameras {serials} not discovered within {timeout_s:g} s (seen: {seen})")

    def restart(self, serial: str | list[str], *extra_args: str) -> None:
        """Restart one camera or several at once (one discovery wait for all)."""
        serials = [serial] if isinstance(serial, str) else list(serial)
        for s in serials:
            self.cameras[s].stop()
            self.cameras[s].start(*extra_args)
        self.wait_discovered(serials)

    def stop(self) -> None:
        for cam in self.cameras.values():
            cam.stop()


@pytest.fixture(scope="module")
def fake_cameras(tmp_path_factory):
    """The running pair; skipped with the reason when the tools are missing or PHNR-L/R already run elsewhere."""
    skip_unless_fake_cameras_can_run()
    from device.cameras.aravis import discover

    clash = [d for d in discover() if d["serial"] in CAMERAS]
    if clash:
        pytest.skip(f"fake cameras with these serials already run (another test run?): {clash}")
    pair = FakeCameraPair(tmp_path_factory.mktemp("fake-cameras"))
    try:
        pair.start()
        yield pair
    finally:
        pair.stop()


@pytest.fixture
def restartable_camera(fake_cameras):
    """The pair, for tests that kill or restart a camera: afterwards both run normally again."""
    yield fake_cameras
    changed = [serial for serial, cam in fake_cameras.cameras.items()
               if not cam.running or cam.extra_args]  # killed, or restarted with extra options
    if changed:
        fake_cameras.restart(changed)
