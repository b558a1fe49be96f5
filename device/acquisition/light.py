"""Light settings: the strobe must enclose the exposure; LED dimming; projector relays; all logged.

Timing, from the trigger edge (controller time): a camera starts exposing
after its trigger latency and exposes for the shutter time; the strobe is lit
from its delay for its width. Paper 002's defaults (strobe 1.5 ms, shutter
0.3 ms) leave margin on both sides. A strobe that does not cover the whole
window would make the image darker than the settings say (and the darkening
depends on jitter), so such settings are refused before arming.
"""

from __future__ import annotations

from protocol import topics
from protocol.errors import UserError

DEFAULT_STROBE_WIDTH_US = 1500  # paper 002
DEFAULT_SHUTTER_S = 0.0003  # paper 002
# Trigger latency assumed for cameras that do not state theirs (the simulated heads' is 100 us).
DEFAULT_TRIGGER_LATENCY_US = 100
PWM_FULL = 65535


class StrobeTimingError(UserError, ValueError):
    """Strobe delay/width that cannot enclose the exposure window; the message names the values."""


def exposure_window_us(exposure_s: float, latency_us: float) -> tuple[float, float]:
    return float(latency_us), float(latency_us) + exposure_s * 1e6


def check_strobe(delay_us: int, width_us: int, exposure_s: float, latency_us: float) -> None:
    """Raise StrobeTimingError unless [delay, delay + width] covers [latency, latency + exposure]."""
    start, end = exposure_window_us(exposure_s, latency_us)
    if width_us <= 0 or delay_us < 0:
        raise StrobeTimingError(f"strobe delay {delay_us} us / width {width_us} us: delay must be >= 0 "
                                f"and width > 0")
    if delay_us > start or delay_us + width_us < end:
        why = "starts after the exposure does" if delay_us > start else "ends before the exposure does"
        raise StrobeTimingError(
            f"strobe {delay_us}..{delay_us + width_us} us (delay {delay_us} us, width {width_us} us) does not "
            f"enclose the exposure {start:g}..{end:g} us (trigger latency {latency_us:g} us + shutter "
            f"{exposure_s * 1e6:g} us): it {why}")


def dimming_raw(levels) -> list[int]:
    """0..1 levels -> the controller's 0..65535 PWM values (one per channel)."""
    out = []
    for ch, level in enumerate(levels):
        if not 0.0 <= float(level) <= 1.0:
            raise UserError(f"dimming level {level!r} for channel {ch} is outside 0 .. 1")
        out.append(round(float(level) * PWM_FULL))
    return out


class Light:
    """The rig's light as set through the drivers; every change is written to /rig/light."""

    def __init__(self, trigger, relay, projector_relays, recorder, latency_us: float):
        self.trigger, self.relay, self.recorder = trigger, relay, recorder
        self.projector_relays = list(projector_relays) if relay is not None else []
        self.latency_us = latency_us
        self.delay_us = 0
        self.width_us = DEFAULT_STROBE_WIDTH_US
        self.exposure_s = DEFAULT_SHUTTER_S
        self.dimming: list[float] = []
        self.projectors_on: bool | None = None
        self.gain: float | None = None  # the cameras' gain as set (the engine keeps it here, for the record)

    def set_strobe(self, delay_us: int, width_us: int, exposure_s: float | None = None) -> None:
        exposure_s = self.exposure_s if exposure_s is None else exposure_s
        check_strobe(delay_us, width_us, exposure_s, self.latency_us)
        self.trigger.set_strobe(int(delay_us), int(width_us))
        self.delay_us, self.width_us, self.exposure_s = int(delay_us), int(width_us), exposure_s
        self.log()

    def check_exposure(self, exposure_s: float) -> None:
        check_strobe(self.delay_us, self.width_us, exposure_s, self.latency_us)

    def set_dimming(self, levels) -> None:
        for ch, raw in enumerate(dimming_raw(levels)):
            self.trigger.set_dimming(ch, raw)
        self.dimming = [float(x) for x in levels]
        self.log()

    def set_projectors(self, on: bool, log: bool = True) -> None:
        for name in self.projector_relays:
            self.relay.set(name, bool(on))
        self.projectors_on = bool(on) if self.projector_relays else None
        if log:
            self.log()

    def state(self) -> dict:
        relays = {}
        if self.relay is not None:
            try:
                relays = self.relay.states()
            except Exception as e:  # a board that is gone: say so in the record rather than fail the capture
                relays = {"error": str(e)}
        return {"strobe_delay_us": self.delay_us, "strobe_width_us": self.width_us,
                "exposure_s": self.exposure_s, "gain": self.gain, "trigger_latency_us": self.latency_us,
                "dimming": self.dimming, "dimming_raw": dimming_raw(self.dimming),
                "relays": relays, "projectors_on": self.projectors_on}

    def log(self) -> None:
        if self.recorder is not None:
            self.recorder.write_json(topics.LIGHT, self.state())
