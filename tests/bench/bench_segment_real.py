"""Plant segmentation on real photographs: the ROMI real_plant views against hand-made reference masks.

Six views of a flowering Arabidopsis against dark cloth (../shared/data/romi, 1440 x 1080 JPEG), each
with a reference mask made by tests/romi_reference.py (hand-placed strokes refined by GrabCut, white
petals not scored). Every segmenter an analysis kind runs (analysis/segment_cli.py KIND_METHOD) and the
default method segment the whole image; a predicted plant pixel within 3 px of a reference plant pixel
counts as right (precision), a reference plant pixel within 3 px of a predicted one as found (recall),
pooled over the views. Without the data folder the benchmark reports nothing and says why.
"""

from __future__ import annotations

import sys

import numpy as np

CMD = ".venv/bin/python -m tests.bench --only bench_segment_real"
TOLERANCE_PX = 3.0


def methods() -> list[str]:
    from analysis.segment_cli import DEFAULT_METHOD, KIND_METHOD

    return list(dict.fromkeys([DEFAULT_METHOD, *KIND_METHOD.values()]))


def scores(refs, method: str) -> dict:
    """Pooled precision / recall over the views, and the share of each image the method calls plant."""
    from analysis import segment
    from analysis.segment_cli import segment_rgb

    right = pred = found = ref_n = 0
    share = []
    for _, rgb, plant, ignore in refs:
        m = segment_rgb(rgb, method)
        p, r = segment.tolerant_precision_recall(m, plant, ignore, TOLERANCE_PX)
        n_pred, n_ref = int((m & ~ignore).sum()), int((plant & ~ignore).sum())
        right += p * n_pred if n_pred else 0
        found += r * n_ref
        pred += n_pred
        ref_n += n_ref
        share.append(float(m.mean()))
    return {"precision": right / pred if pred else 0.0, "recall": found / ref_n, "share": share}


def run() -> list[dict]:
    from tests.romi_reference import DEFAULT_DATA, load_references

    refs = load_references()
    if not refs:
        print(f"   bench_segment_real: no ROMI views under {DEFAULT_DATA}; skipped", file=sys.stderr)
        return []
    views = ", ".join(name for name, *_ in refs)
    ref_share = np.mean([p.mean() for _, _, p, _ in refs])
    out = []
    for method in methods():
        s = scores(refs, method)
        note = (f"{len(refs)} ROMI views ({views}); {TOLERANCE_PX:g} px tolerance, petals not scored; the method "
                f"labels {100 * min(s['share']):.1f}-{100 * max(s['share']):.1f} % of each image plant, the "
                f"reference {100 * ref_share:.1f} % on average")
        for what in ("precision", "recall"):
            out.append({"name": f"segment_real_{what}_{method}", "value": float(s[what]), "unit": "fraction",
                        "command": CMD, "note": note})
    return out
