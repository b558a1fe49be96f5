"""One log analysed where the work runs (a pool worker, a Dask worker or this process), into a record."""

from __future__ import annotations

import contextlib
import time
import traceback
from pathlib import Path

from protocol.errors import UserError

from ..logdamage import read_damaged


def analyse_one(log: str, out_dir: str, single_thread: bool = True, settings_values: dict | None = None,
                allow_damaged: bool = False) -> dict:
    """Analyse one log into out_dir and return its record; a failure is a record too (with its one-line reason).
    ``settings_values``: the analysis settings given ({kind: {name: value}}, analysis.settings).

    Runs in a pool worker, a Dask worker or in-process. The record holds the rows, so the
    batch's tables never depend on files written where the work ran.
    """
    import shutil

    t0 = time.perf_counter()
    out = Path(out_dir)
    if out.is_dir():
        shutil.rmtree(out)  # what an interrupted or older run left of this log
    out.mkdir(parents=True, exist_ok=True)
    if single_thread:
        import cv2

        cv2.setNumThreads(1)
    try:
        from analysis.pipeline import analyze

        result = analyze(log, out, rrd=False, workers=1 if single_thread else None, settings_values=settings_values,
                         allow_damaged=allow_damaged)
    except UserError as e:
        with contextlib.suppress(OSError):
            out.rmdir()  # nothing written: no empty folder left behind
        reason = one_line(str(e))
        reason = reason if log in reason else f"{log}: {reason}"
        return {"ok": False, "reason": reason, "seconds": time.perf_counter() - t0}
    except Exception as e:  # a bug or a resource failure: reported for this log, the batch goes on
        (out / "error.txt").write_text(traceback.format_exc())
        reason = one_line(f"{log}: {type(e).__name__}: {e}") + f" (traceback in {out}/error.txt)"
        return {"ok": False, "reason": reason, "seconds": time.perf_counter() - t0}
    traits = [[str(t.sample), str(t.trait), float(t.value), str(t.unit), str(t.method)] for t in result.traits]
    truth = [_truth_row(r) for r in result.truth_rows]
    return {"ok": True, "traits": traits, "truth": truth, "pairs": int(result.pairs), "damaged": read_damaged(out),
            "settings": settings_values or {}, "seconds": time.perf_counter() - t0}


def _truth_row(r: dict) -> list:
    # truth.csv gained a sample column; the older rows were all of the plant.
    return [str(r.get("sample", "plant")), str(r["trait"]), float(r["measured"]), float(r["truth"]),
            float(r["abs_error"]), float(r["rel_error"])]


def one_line(text: str) -> str:
    lines = [s.strip() for s in str(text).splitlines() if s.strip()]
    return lines[0] if lines else "unknown error"
