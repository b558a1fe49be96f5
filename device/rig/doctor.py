"""`phenorig doctor --config RIG.toml`: is every configured device present and answering?

One row per device, each checked on its own (open, ask for its identity or a
reading, close), so one broken link does not hide the others. Exits non-zero
naming each device that failed.
"""

from __future__ import annotations

import sys
import tomllib

from .config import SCHEMA, RigConfig, load
from .devices import check_part, configured_parts


def run_doctor(cfg) -> list:
    sim = None
    if cfg.uses_sim():
        from .sim_rig import SimRig

        sim = SimRig(cfg)
    try:
        return [check_part(part, cfg, sim) for part in configured_parts(cfg)]
    finally:
        if sim is not None:
            sim.close()


def implicit_sim(cfg: RigConfig) -> list[str]:
    """Sections with no `backend` line that the simulator stands in for (the schema's default)."""
    raw = tomllib.loads(cfg.text)
    return [name for name, spec in SCHEMA.items()
            if "backend" in spec and "backend" not in raw.get(name, {}) and cfg[name]["backend"] == "sim"]


def main(args) -> int:
    cfg = load(args.config)
    implicit = implicit_sim(cfg)
    if implicit:
        print(f"note: {cfg.source}: no backend line in {', '.join(f'[{n}]' for n in implicit)}: the simulator "
              "stands in for them (write backend = \"sim\" to mean it, or the real link's backend)")
    checks = run_doctor(cfg)
    widths = [max(len(r) for r in col) for col in zip(("device", "backend", "link"),
                                                        *[(c.part, c.backend, c.link) for c in checks])]
    print(f"{'device':<{widths[0]}}  {'backend':<{widths[1]}}  {'link':<{widths[2]}}  status  detail")
    for c in checks:
        print(f"{c.part:<{widths[0]}}  {c.backend:<{widths[1]}}  {c.link:<{widths[2]}}  "
              f"{'ok' if c.ok else 'FAIL':<6}  {c.detail}")
    failed = [c.part for c in checks if not c.ok]
    if failed:
        print(f"phenorig doctor: {len(failed)} of {len(checks)} devices failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    print(f"all {len(checks)} devices answer")
    return 0
