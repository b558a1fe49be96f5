"""The trigger modes: what decides when the engine fires.

- turntable: move, settle, shoot (once, or with and without projection), next view;
  a device that drops off mid-scan is reconnected and the capture repeated.
- free_run: the controller fires at rate_hz on its own clock (no host timing in the loop).
- distance: one pair every spacing_m of odometry travel (the CAN reader's on_distance hands
  the step to this thread, which fires: the reader must stay quick).
- single: shoot_once() pairs, one after the other.

Each stops after `pairs` or `duration_s` (0: until stop_event), and returns its outcomes.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

from protocol import images, topics

from ..drivers.errors import DeviceTimeout, LinkClosed
from .pairing import Drop, Pair


@dataclass
class ModeResult:
    pairs: int = 0
    drops: int = 0
    angles_deg: list[float] = field(default_factory=list)
    resumes: int = 0

    def add(self, outcome) -> bool:
        ok = isinstance(outcome, Pair)
        self.pairs += ok
        self.drops += isinstance(outcome, Drop)
        return ok


def _limits_reached(plan: dict, t0: float, done: int, stop_event: threading.Event | None, eng=None) -> bool:
    """The plan's end, a stop asked for, or (eng given) a recorder that takes no more writes."""
    if stop_event is not None and stop_event.is_set():
        return True
    if eng is not None and eng.recording_stopped:
        return True
    if plan["pairs"] and done >= plan["pairs"]:
        return True
    return bool(plan["duration_s"]) and time.monotonic() - t0 >= plan["duration_s"]


RECONNECT_TIMEOUT_S = 30.0


def links_lost(eng) -> bool:
    return not eng.trigger.connected or any(s == "lost" for s in eng.device_states.values())


def recover_links(eng, then: str, timeout_s: float = RECONNECT_TIMEOUT_S) -> None:
    """Reconnect every device that lost its link (with backoff, bounded); a restarted controller, or a
    camera whose frame counter restarted, means re-arming (cameras restarted, pairing re-based)."""
    tt, trig = eng.rig.turntable, eng.trigger
    lost_cameras = [n for n, s in eng.device_states.items() if s == "lost"]
    for name in lost_cameras:
        eng.cameras[name].reconnect(timeout_s)
        eng.device_states[name] = "ok"
    if lost_cameras and trig.connected:
        eng.rearm()
        eng._fault(f"camera {', '.join(lost_cameras)}", f"camera reconnected, pairing re-based; {then}", True)
    if tt is not None and not tt.connected:
        tt.reconnect(timeout_s)
        eng._fault("turntable", f"turntable reconnected; {then}", True)
    if not trig.connected:
        trig.reconnect(timeout_s)
        eng.rearm()
        eng._fault("trigger controller", f"trigger controller reconnected and re-armed; {then}", True)
    if eng.relay is not None and not eng.relay.connected:
        eng.relay.reconnect(timeout_s)
        eng._fault("relay board", f"relay board reconnected; {then}", True)


class TurntableRunner:
    MAX_RESUMES_PER_CAPTURE = 3
    RECONNECT_TIMEOUT_S = 30.0

    def __init__(self, engine, angles_deg: list[float], projection: str = "off", progress=None):
        self.engine, self.angles_deg, self.progress = engine, list(angles_deg), progress
        has_relay = engine.relay is not None and engine.light.projector_relays
        self.states = {"off": [False], "on": [True], "both": [False, True]}[projection] if has_relay else [None]
        self.result = ModeResult()

    def run(self, stop_event=None) -> ModeResult:
        for view, angle in enumerate(self.angles_deg):
            self.engine.hold_if_paused(stop_event, self.result.pairs)  # a pause holds between views
            if (stop_event is not None and stop_event.is_set()) or self.engine.recording_stopped:
                break
            ok_all, pos = True, angle
            for projection in self.states:
                pos, outcome = self._resuming(view, angle, projection)
                ok_all &= self.result.add(outcome)
            self.result.angles_deg.append(pos)
            if self.progress:
                self.progress(view + 1, len(self.angles_deg), pos, ok_all)
        return self.result

    def _resuming(self, view, angle, projection):
        for attempt in range(self.MAX_RESUMES_PER_CAPTURE + 1):
            try:
                return self._shoot(view, angle, projection)
            except (LinkClosed, DeviceTimeout) as e:
                if attempt == self.MAX_RESUMES_PER_CAPTURE:
                    raise
                self.engine._fault(str(e).split(":", 1)[0] if ":" in str(e) else "rig", str(e), False)
                self._recover()
                self.result.resumes += 1
        raise AssertionError("unreachable")

    def _recover(self) -> None:
        recover_links(self.engine, "view repeated", self.RECONNECT_TIMEOUT_S)

    def _shoot(self, view, angle, projection):
        eng, c = self.engine, self.engine.cfg
        if any(s == "lost" for s in eng.device_states.values()):
            raise LinkClosed("camera: a camera's link was lost")  # resumed by _resuming
        tt = eng.rig.turntable
        tt.move_to(angle)
        pos = tt.wait_settled(angle, c["turntable"]["settle_tolerance_deg"], c["turntable"]["move_timeout_s"])
        now = time.monotonic_ns()
        eng.rec.write_json(topics.TURNTABLE, {"angle_rad": math.radians(pos), "target_rad": math.radians(angle),
                                              "state": "Idle", "settled": True}, now)
        eng.rec.write_protobuf(topics.TF, images.turntable_transform(math.radians(pos), now), now)
        context = {"mode": "turntable", "view": view, "turntable_angle_rad": math.radians(pos)}
        if projection is not None:
            if eng.light.projectors_on != projection:
                eng.set_projectors(projection)
            context["projection"] = projection
        outcome = eng.capture(context)
        if isinstance(outcome, Drop) and any(s == "lost" for s in eng.device_states.values()):
            raise LinkClosed(f"camera: lost during view {view}; the drop is logged and the view repeated")
        return pos, outcome


class FreeRunRunner:
    def __init__(self, engine, plan: dict):
        self.engine, self.plan = engine, plan

    def run(self, stop_event=None) -> ModeResult:
        eng, plan = self.engine, self.plan
        before = dict(eng.pairer.counters)
        t0 = time.monotonic()
        eng.start_streaming(plan["rate_hz"], plan["pairs"])
        resumes = 0
        try:
            while not (eng.budget_spent.is_set() or _limits_reached({**plan, "pairs": 0}, t0, 0, stop_event, eng)):
                if links_lost(eng):  # unplugged: log it, wait for it, carry on streaming
                    eng._fault("rig", "a device link was lost during free-run", False)
                    eng.stop_streaming()
                    recover_links(eng, "free-run resumed")
                    done = _counted(eng, before)
                    remaining = plan["pairs"] - done.pairs - done.drops if plan["pairs"] else 0
                    if plan["pairs"] and remaining <= 0:
                        break
                    eng.start_streaming(plan["rate_hz"], remaining)
                    resumes += 1
                if eng.pause_requested.is_set():  # stop the controller's clock, hold, go on with what is left
                    eng.stop_streaming()
                    eng.wait_idle(eng.pairer.timeout_s + 1.0)
                    done = _counted(eng, before)
                    t0 += eng.hold_if_paused(stop_event, done.pairs)  # paused time is not session time
                    remaining = plan["pairs"] - done.pairs - done.drops if plan["pairs"] else 0
                    if (plan["pairs"] and remaining <= 0) or (stop_event is not None and stop_event.is_set()):
                        break
                    eng.start_streaming(plan["rate_hz"], remaining)
                time.sleep(0.02)
        finally:
            eng.stop_streaming()
        if not eng.recording_stopped:
            eng.wait_idle(eng.pairer.timeout_s + 1.0)
        result = _counted(eng, before)
        result.resumes = resumes
        return result


class DistanceRunner:
    """One pair every spacing_m of travel.

    J1939 odometry arrives every 100 ms (0.15 m at 1.5 m/s), coarser than the 0.2 m spacing, so
    the runner dead-reckons between frames: distance now = last reported distance + speed x time
    since that report (at most MAX_EXTRAPOLATION_S ahead, so a silent bus cannot run away), and
    fires when that crosses the next step. Each pair records the estimate it fired at and the
    last reported distance.
    """

    POLL_S = 0.002
    MAX_EXTRAPOLATION_S = 0.3

    def __init__(self, engine, plan: dict):
        if engine.odometry is None:
            raise LinkClosed("odometry: distance mode needs the odometry ([odometry] backend is 'none')")
        self.engine, self.plan = engine, plan

    def distance_now(self) -> tuple[float, float] | None:
        """(estimated distance now, last reported distance), or None before the first report."""
        odo = self.engine.odometry
        last_ns = odo.last_update_ns
        if last_ns is None:
            return None
        reported = odo.distance_m
        try:
            speed = odo.speed_m_s or 0.0
        except Exception:  # stale bus: no extrapolation
            return reported, reported
        ahead = min(self.MAX_EXTRAPOLATION_S, max(0.0, (time.monotonic_ns() - last_ns) / 1e9))
        return reported + abs(speed) * ahead, reported

    def run(self, stop_event=None) -> ModeResult:
        eng, plan = self.engine, self.plan
        spacing = plan["spacing_m"]
        before = dict(eng.pairer.counters)
        t0 = time.monotonic()
        fired, start, step, resumes = 0, None, 1, 0
        getattr(getattr(eng.rig, "sim", None), "start_pass", lambda: None)()  # a simulated vehicle sets off now
        while not _limits_reached(plan, t0, fired, stop_event, eng):
            if eng.pause_requested.is_set():  # the steps count on from where the vehicle is at resume
                at_pause = self.distance_now()
                t0 += eng.hold_if_paused(stop_event, fired)
                at_resume = self.distance_now()
                if start is not None and at_pause is not None and at_resume is not None:
                    start += at_resume[0] - at_pause[0]
                continue
            if links_lost(eng):  # the steps passed meanwhile are missed, and logged as such
                eng._fault("rig", "a device link was lost during the distance pass", False)
                recover_links(eng, "distance pass resumed")
                resumes += 1
            now = self.distance_now()
            if now is None:
                time.sleep(self.POLL_S)
                continue
            estimate, reported = now
            if start is None:
                start = reported  # steps count from where the session found the vehicle
            if estimate - start < step * spacing:
                time.sleep(self.POLL_S)
                continue
            ticket = eng.queue_capture({"mode": "distance", "distance_m": round(estimate - start, 4),
                                        "distance_step": step, "odometry_distance_m": round(reported - start, 4),
                                        "odometry_start_m": round(start, 4)})
            try:
                eng.trigger.fire()
                fired += 1
            except Exception as e:  # a refused or lost fire is a missed step, logged; keep driving
                eng._forget(ticket)
                eng._fault("trigger controller", f"distance step {step} at {estimate - start:.3f} m not fired: {e}",
                           True)
            step += 1
        if not eng.recording_stopped:  # frames still in flight could not be recorded: do not wait for them
            eng.wait_idle(eng.pairer.timeout_s + 1.0)
        result = _counted(eng, before)
        result.resumes = resumes
        return result


class SingleRunner:
    def __init__(self, engine, plan: dict):
        self.engine, self.plan = engine, plan
        relay = engine.relay is not None and engine.light.projector_relays
        self.states = {"off": [False], "on": [True], "both": [False, True]}[plan["projection"]] if relay else [None]

    def run(self, stop_event=None) -> ModeResult:
        eng, plan = self.engine, {**self.plan, "pairs": self.plan["pairs"] or 1}
        result, t0, shots = ModeResult(), time.monotonic(), 0
        while True:
            t0 += eng.hold_if_paused(stop_event, result.pairs)
            if _limits_reached(plan, t0, shots, stop_event, eng):
                break
            for projection in self.states:
                context = {}
                if projection is not None:
                    if eng.light.projectors_on != projection:
                        eng.set_projectors(projection)
                    context["projection"] = projection
                result.add(eng.shoot_once(context))
            shots += 1
        return result


def _counted(eng, before: dict) -> ModeResult:
    after = eng.pairer.counters
    return ModeResult(pairs=after["pairs"] - before["pairs"], drops=after["drops"] - before["drops"])


def runner_for(engine, plan: dict, angles_deg=None, progress=None):
    mode = engine.mode
    if mode == "turntable":
        return TurntableRunner(engine, angles_deg, plan["projection"], progress)
    return {"free_run": FreeRunRunner, "distance": DistanceRunner, "single": SingleRunner}[mode](engine, plan)
