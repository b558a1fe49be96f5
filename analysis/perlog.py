"""The per-log loop the pair-by-pair analyses share (canopy, row, seedling, turntable).

Each kind brings its per-pair job (a picklable factory, run in analysis.pairpool's
workers) and does with each result what is its own; the loop owns the rest:
the log's rectifier, the step timings, the rrd recording, the "no complete
stereo pairs" error, the pairs that could not be measured, traits.csv, the
truth scoring hand-off and closing the recording (also when the analysis fails).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from . import traits
from .logread import LogError
from .pairpool import analysed_pairs
from .results import Result
from .stereo import Rectifier


class PerLog:
    """One analysis of one log: ``with PerLog(reader, info, out, rrd) as run: for n, pair, res in run.analysed(...)``."""

    def __init__(self, reader, info, out: Path, rrd: bool = True, recording: Callable | None = None):
        """``recording(path, rect)``: the kind's own rerun recording (default analysis.rrd.AnalysisRecording)."""
        self.reader, self.info, self.out = reader, info, Path(out)
        self.rect = Rectifier.from_calibration(info.calibration)
        self.timings: dict = {}
        self.pairs = 0
        self.skipped: list[tuple[str, str]] = []
        self.rec = None
        if rrd:
            if recording is None:
                from .rrd import AnalysisRecording as recording
            self.rec = recording(self.out / "analysis.rrd", self.rect)

    def __enter__(self) -> PerLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.rec is not None:
            self.rec.close()
            self.rec = None

    def analysed(self, factory: Callable, args: tuple, workers: int | None,
                 truth: bool = False) -> Iterator[tuple[int, object, object]]:
        """(index, pair, factory(*args)(pair, timings)) of every complete pair, in log order, on ``workers``
        processes (analysis.pairpool); ``truth``: the pairs carry the simulator's per-pair truth (an oracle's
        input only). A log without a complete pair is a LogError once the loop is done."""
        for pair, res in analysed_pairs(factory, args, self.reader.pairs(truth=truth), workers, self.timings):
            yield self.pairs, pair, res
            self.pairs += 1
        if self.pairs == 0:
            raise LogError(f"{self.reader.path}: the log has no complete stereo pairs")

    def log_view(self, index: int, pair, view) -> None:
        """The pair's view into the recording, if there is one and the job gave a view."""
        if self.rec is not None and view is not None:
            self.rec.log_view(index, pair, view)

    def skip(self, sample: str, reason: str) -> None:
        """A pair that could not be measured, and why."""
        self.skipped.append((sample, reason))

    def check_skipped(self) -> None:
        """LogError if no pair could be measured; a warning naming the first few if some could not."""
        skipped, n = self.skipped, self.pairs
        if n and len(skipped) == n:
            raise LogError(f"{self.reader.path}: none of its {n} pairs could be measured: {skipped[0][1]}")
        if skipped:
            names = ", ".join(name for name, _ in skipped[:5]) + (", ..." if len(skipped) > 5 else "")
            print(f"phenorig analyze: warning: {len(skipped)} of {n} pairs skipped ({names}): {skipped[0][1]}",
                  file=sys.stderr)

    def finish(self, measured: list, diagnostics: dict, truth: Callable[[], list] | None = None,
               pairs: int | None = None) -> Result:
        """traits.csv of ``measured`` and the Result; ``truth()`` (the kind's scoring, which writes truth.csv)
        for its truth rows, given only for a log with simulator truth."""
        self.check_skipped()
        traits.write_traits_csv(self.out / "traits.csv", measured)
        result = Result(measured, timings=self.timings, pairs=self.pairs if pairs is None else pairs,
                        diagnostics=diagnostics)
        if truth is not None:
            result.truth_rows = truth()
        return result
