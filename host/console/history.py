"""The last minutes of the rig's figures, kept by the console for its plots.

One point a health message (about once a second) for each series; a gap (the rig unreachable)
is a None point, so a plot breaks its line there instead of drawing across the outage.
"""

from __future__ import annotations

import collections
import time

WINDOW_S = 600.0  # ten minutes


def health_points(health: dict) -> dict[str, float | None]:
    """The plotted series of one logger health message (protocol/control.py)."""
    acq = health.get("acquisition") or {}
    light = acq.get("light") or {}
    cams = health.get("cameras") or {}
    temps = health.get("temperatures_c") or {}
    pts: dict[str, float | None] = {}
    for cam in ("left", "right"):
        st = cams.get(cam) or {}
        share = st.get("saturated_share")
        pts[f"saturated_pct_{cam}"] = round(share * 100, 3) if share is not None else None
        pts[f"exposure_us_{cam}"] = round(st["exposure_s"] * 1e6, 2) if st.get("exposure_s") is not None else None
        pts[f"gain_{cam}"] = st.get("gain")
    pts["strobe_delay_us"] = light.get("strobe_delay_us")
    pts["strobe_width_us"] = light.get("strobe_width_us")
    pts["pair_rate_hz"] = round(acq["pair_rate_hz"], 3) if acq.get("pair_rate_hz") is not None else None
    pts["drops"] = acq.get("drops")
    pts["queue_depth"] = (health.get("recorder") or {}).get("queue_depth", acq.get("queue_depth"))
    pts["disk_free_gb"] = round(health["disk_free_bytes"] / 1e9, 3) if health.get("disk_free_bytes") else None
    pts["temperature_max_c"] = max(temps.values()) if temps else None
    pts["light_lux"] = health.get("light_lux")
    return pts


class History:
    def __init__(self, window_s: float = WINDOW_S):
        self.window_s = window_s
        self.series: dict[str, collections.deque] = {}

    def add(self, points: dict[str, float | None], t: float | None = None) -> dict[str, list]:
        """Append one point per series; returns what was added ({name: [t, v]}) for the browsers."""
        t = time.time() if t is None else t
        added = {}
        for name, v in points.items():
            q = self.series.setdefault(name, collections.deque())
            q.append((t, v))
            while q and q[0][0] < t - self.window_s:
                q.popleft()
            added[name] = [t, v]
        return added

    def gap(self, t: float | None = None) -> dict[str, list]:
        """A break in every series (the rig went away)."""
        return self.add({name: None for name in self.series}, t)

    def snapshot(self) -> dict[str, list]:
        return {name: [list(p) for p in q] for name, q in self.series.items()}
