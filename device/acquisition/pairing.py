"""Pair the two cameras' frames by trigger id; account for every frame that does not pair.

Both cameras are exposed by the same trigger edge. The cameras are started
before the controller is armed, so a camera's frame counter n answers the n-th
trigger after arming: trigger id ``base + n - 1``, where ``base`` is the
controller's next trigger id at arming (``rebase()`` after every re-arm, e.g.
after a reconnect, when the cameras are restarted too). Frames and trigger
events may arrive in any order and from any thread; a trigger is resolved as
soon as its event and one frame per camera are in, or as a drop once
``timeout_s`` has passed since the first of them was seen. A drop is final:
frames that arrive for it later are counted as ``late`` and discarded, a
second frame for the same (camera, id) as ``duplicates``. Nothing is ever
paired across ids.

Clock skew. Each camera stamps frames with its own clock, the controller its
events with its microsecond clock. Per camera, the offset
``camera_ns - controller_us * 1000`` is estimated as the median over the first
``CLOCK_SYNC_PAIRS`` complete pairs, then tracked with a slow exponential
update (gain ``CLOCK_TRACK_GAIN``) so that slow drift does not accumulate
while per-pair jitter still shows. Each frame's residual is its offset minus
the estimate; a pair's ``skew_ns`` is left residual minus right residual: how
far apart the two exposures started in controller time (0 for a perfect
shared trigger). Once the estimate is settled, a frame whose residual exceeds
``max_residual_us`` does not belong to the trigger its counter maps to (a
camera that missed an edge): it is counted as ``mismatched`` and the trigger
becomes a drop, never a wrong pair.

Free cameras (webcams on a software trigger) stamp a frame when it arrives,
not when it was exposed, so for them (``max_gap_s``) the residual check is off
and a pair is complete only if its frames arrived within ``max_gap_s`` of
each other; frames further apart are counted as ``apart`` and the trigger
becomes a drop.
"""

from __future__ import annotations

import queue
import statistics
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

CLOCK_SYNC_PAIRS = 8
CLOCK_TRACK_GAIN = 0.02
DEFAULT_MAX_RESIDUAL_US = 2000.0  # well under the 5 ms period of the fastest plan (200 Hz)
RESOLVED_MEMORY = 4096  # resolved ids remembered to tell late and duplicate frames apart


@dataclass
class Pair:
    trigger_id: int
    controller_us: int
    host_ns: int  # when the trigger event reached the host
    frames: dict[str, Any]  # camera -> Frame (frame_id, timestamp_ns, image, ...)
    skew_ns: int
    residual_ns: dict[str, int]


@dataclass
class Drop:
    trigger_id: int
    controller_us: int | None  # None: the trigger event itself never came
    host_ns: int | None
    frames: dict[str, Any]  # the frames that did arrive
    missing: list[str]  # cameras without a (matching) frame; "trigger" if the event is missing
    reason: str


@dataclass
class _Pending:
    first_seen: float
    event: tuple[int, int] | None = None  # (controller_us, host_ns)
    frames: dict[str, Any] = field(default_factory=dict)


class ClockSync:
    """One camera's clock offset to the controller clock (see the module docstring)."""

    def __init__(self, sync_pairs: int = CLOCK_SYNC_PAIRS, gain: float = CLOCK_TRACK_GAIN):
        self.sync_pairs = sync_pairs
        self.gain = gain
        self._samples: list[int] = []
        self.offset_ns: float | None = None

    @property
    def settled(self) -> bool:
        return len(self._samples) >= self.sync_pairs

    def residual_ns(self, camera_ns: int, controller_us: int) -> int:
        """The residual against the current estimate (0 before any estimate)."""
        if self.offset_ns is None:
            return 0
        return int(round(camera_ns - controller_us * 1000 - self.offset_ns))

    def update(self, camera_ns: int, controller_us: int) -> None:
        sample = camera_ns - controller_us * 1000
        if not self.settled:
            self._samples.append(sample)
            self.offset_ns = float(statistics.median(self._samples))
        else:
            self.offset_ns += self.gain * (sample - self.offset_ns)

    def reset(self) -> None:
        self._samples.clear()
        self.offset_ns = None


class Pairer:
    """Thread-safe; every outcome (Pair or Drop) goes to ``results`` in the order it was decided."""

    def __init__(self, cameras=("left", "right"), timeout_s: float = 10.0, clock=time.monotonic,
                 max_residual_us: float = DEFAULT_MAX_RESIDUAL_US, max_gap_s: float | None = None):
        self.cameras = tuple(cameras)
        self.timeout_s = timeout_s
        self.max_residual_us = max_residual_us
        self.max_gap_s = max_gap_s
        self._clock = clock
        self._lock = threading.Lock()
        self._pending: dict[int, _Pending] = {}
        self._resolved: OrderedDict[int, set[str]] = OrderedDict()  # id -> cameras whose frame was seen
        self._base = 1
        self._last_id: int | None = None  # seal(): ids beyond are ignored
        self.clocks = {cam: ClockSync() for cam in self.cameras}
        self.results: queue.Queue[Pair | Drop] = queue.Queue()
        self.counters = {"pairs": 0, "drops": 0, "duplicates": 0, "late": 0, "mismatched": 0,
                         "after_stop": 0, "frames": 0, "events": 0, "apart": 0}

    # ---- epochs --------------------------------------------------------
    def rebase(self, next_trigger_id: int, reason: str = "controller re-armed") -> None:
        """The controller is about to be armed with next_trigger_id and the cameras' counters are at 0.
        Every trigger still pending is dropped (its frames can no longer be told apart)."""
        with self._lock:
            for tid in sorted(self._pending):
                self._drop(tid, f"{reason} before it completed")
            self._resolved.clear()
            self._base = next_trigger_id
            self._last_id = None

    def seal(self, last_trigger_id: int | None) -> None:
        """Acquisition stopped after last_trigger_id: anything later is not part of the session."""
        with self._lock:
            self._last_id = last_trigger_id if last_trigger_id is not None else self._base - 1
            for tid in [t for t in self._pending if t > self._last_id]:
                del self._pending[tid]
                self.counters["after_stop"] += 1

    def unseal(self) -> None:
        """Acquisition goes on after a seal (a paused session resumed): later ids count again."""
        with self._lock:
            self._last_id = None

    def trigger_id_of(self, frame_id: int) -> int:
        return self._base + frame_id - 1

    # ---- inputs --------------------------------------------------------
    def add_event(self, trigger_id: int, controller_us: int, host_ns: int | None = None) -> None:
        with self._lock:
            self.counters["events"] += 1
            if self._ignored(trigger_id) or trigger_id in self._resolved:
                return
            p = self._pending_for(trigger_id)
            p.event = (int(controller_us), int(host_ns if host_ns is not None else time.monotonic_ns()))
            self._try_complete(trigger_id)
            self._expire_locked()

    def add_frame(self, camera: str, frame) -> None:
        """A frame as a camera delivered it (frame.frame_id is the camera's counter since start)."""
        with self._lock:
            self.counters["frames"] += 1
            tid = self.trigger_id_of(frame.frame_id)
            if self._ignored(tid):
                return
            if tid in self._resolved:
                seen = self._resolved[tid]
                self.counters["duplicates" if camera in seen else "late"] += 1
                seen.add(camera)
                return
            p = self._pending_for(tid)
            if camera in p.frames:
                self.counters["duplicates"] += 1
                return
            p.frames[camera] = frame
            self._try_complete(tid)
            self._expire_locked()

    def expire(self) -> None:
        """Drop every trigger that has waited longer than timeout_s (call it regularly)."""
        with self._lock:
            self._expire_locked()

    def flush(self, reason: str = "acquisition stopped") -> None:
        """Drop everything still pending now, without waiting for the timeout."""
        with self._lock:
            for tid in sorted(self._pending):
                self._drop(tid, reason)

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._pending)

    # ---- internals (lock held) -------------------------------------------
    def _ignored(self, tid: int) -> bool:
        if self._last_id is not None and tid > self._last_id:
            self.counters["after_stop"] += 1
            return True
        return False

    def _pending_for(self, tid: int) -> _Pending:
        p = self._pending.get(tid)
        if p is None:
            p = self._pending[tid] = _Pending(self._clock())
        return p

    def _try_complete(self, tid: int) -> None:
        p = self._pending[tid]
        if p.event is None or any(cam not in p.frames for cam in self.cameras):
            return
        controller_us, host_ns = p.event
        if self.max_gap_s is not None and self._apart(tid, p):
            return
        bad = [cam for cam in self.cameras if self.max_gap_s is None and self.clocks[cam].settled and abs(
            self.clocks[cam].residual_ns(p.frames[cam].timestamp_ns, controller_us)) > self.max_residual_us * 1000]
        if bad:
            self.counters["mismatched"] += len(bad)
            for cam in bad:
                p.frames.pop(cam)
            self._drop(tid, "frame timestamp does not match the trigger (camera missed an edge?)", missing=bad)
            return
        for cam in self.cameras:
            self.clocks[cam].update(p.frames[cam].timestamp_ns, controller_us)
        residual = {cam: self.clocks[cam].residual_ns(p.frames[cam].timestamp_ns, controller_us)
                    for cam in self.cameras}
        del self._pending[tid]
        self._remember(tid, set(p.frames))
        skew = residual[self.cameras[0]] - residual[self.cameras[-1]]
        self.counters["pairs"] += 1
        self.results.put(Pair(tid, controller_us, host_ns, dict(p.frames), skew, residual))

    def _apart(self, tid: int, p: _Pending) -> bool:
        """Free cameras: drop the trigger if its frames arrived more than max_gap_s apart."""
        stamps = {cam: p.frames[cam].timestamp_ns for cam in self.cameras}
        gap_ns = max(stamps.values()) - min(stamps.values())
        if gap_ns <= self.max_gap_s * 1e9:
            return False
        late = max(stamps, key=stamps.get)
        self.counters["apart"] += 1
        p.frames.pop(late)
        self._drop(tid, f"frames arrived {gap_ns / 1e6:.1f} ms apart, more than the "
                        f"{self.max_gap_s * 1000:g} ms tolerance (cameras not synchronised)", missing=[late])
        return True

    def _drop(self, tid: int, reason: str, missing: list[str] | None = None) -> None:
        p = self._pending.pop(tid)
        if missing is None:
            missing = ([] if p.event else ["trigger"]) + [c for c in self.cameras if c not in p.frames]
        self._remember(tid, set(p.frames))
        self.counters["drops"] += 1
        cus, hns = p.event if p.event else (None, None)
        self.results.put(Drop(tid, cus, hns, dict(p.frames), missing, reason))

    def _remember(self, tid: int, cams: set[str]) -> None:
        self._resolved[tid] = cams
        while len(self._resolved) > RESOLVED_MEMORY:
            self._resolved.popitem(last=False)

    def _expire_locked(self) -> None:
        now = self._clock()
        for tid in sorted(t for t, p in self._pending.items() if now - p.first_seen > self.timeout_s):
            p = self._pending[tid]
            missing = ([] if p.event else ["trigger"]) + [c for c in self.cameras if c not in p.frames]
            self._drop(tid, f"no {' or '.join(missing)} within {self.timeout_s:g} s")
