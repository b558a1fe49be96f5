"""The per-log loop the pair-by-pair analyses share: order, the log's errors, skipped pairs, outputs, the recording."""

from types import SimpleNamespace

import pytest

from analysis.logread import LogError
from analysis.perlog import PerLog
from analysis.traits import Trait
from hil_sim.optics import SimStereoRig


class Reader:
    def __init__(self, pairs):
        self.path, self._pairs = "x.mcap", pairs

    def pairs(self, truth=False):
        return iter(self._pairs)


class Double:
    """A per-pair job: the pair's number twice."""

    def __call__(self, pair, timings):
        timings.setdefault("double", []).append(0.0)
        return 2 * pair.sequence


class Recording:
    closed: list = []

    def __init__(self, path, rect):
        self.views = []

    def log_view(self, index, pair, view):
        self.views.append((index, view))

    def close(self):
        Recording.closed.append(self)


@pytest.fixture(scope="module")
def info():
    return SimpleNamespace(calibration=SimStereoRig.default(160, 128).calibration, sim_truth=None)


def pairs(*seqs):
    return [SimpleNamespace(sequence=s) for s in seqs]


def test_results_in_log_order_then_traits_and_truth(info, tmp_path):
    with PerLog(Reader(pairs(3, 1, 2)), info, tmp_path, rrd=True, recording=Recording) as run:
        got = [(n, pair.sequence, res) for n, pair, res in run.analysed(Double, (), workers=1)]
        for n, pair, res in got:
            run.log_view(n, pair, {"value": res})
        result = run.finish([Trait("pair_0000", "leaf_area", 1.0, "m2", "m")], {"d": 1}, truth=lambda: ["row"])
    assert got == [(0, 3, 6), (1, 1, 2), (2, 2, 4)]
    assert result.pairs == 3 and result.truth_rows == ["row"] and result.timings["double"] == [0.0] * 3
    assert (tmp_path / "traits.csv").read_text().splitlines()[1].startswith("pair_0000,leaf_area")
    assert run.rec is None and len(Recording.closed[-1].views) == 3  # closed once, with every view


def test_a_log_without_a_complete_pair_is_one_error_and_the_recording_is_closed(info, tmp_path):
    n_closed = len(Recording.closed)
    with pytest.raises(LogError, match=r"^x.mcap: the log has no complete stereo pairs$"):
        with PerLog(Reader([]), info, tmp_path, recording=Recording) as run:
            for _ in run.analysed(Double, (), workers=1):
                pass
    assert len(Recording.closed) == n_closed + 1
    assert not (tmp_path / "traits.csv").exists()


def test_skipped_pairs_warn_and_all_skipped_is_an_error(info, tmp_path, capsys):
    run = PerLog(Reader(pairs(0, 1)), info, tmp_path, rrd=False)
    for n, _, _ in run.analysed(Double, (), workers=1):
        if n == 1:
            run.skip(f"pair_{n:04d}", "too dark")
    run.finish([], {})
    assert "warning: 1 of 2 pairs skipped (pair_0001): too dark" in capsys.readouterr().err
    run.skip("pair_0000", "blank")
    with pytest.raises(LogError, match="none of its 2 pairs could be measured: too dark"):
        run.finish([], {})
