"""Per-pixel label values of the simulator's ground truth (and of any labelled image)."""

BACKGROUND = 0
TURNTABLE = 1
POT = 2
SOIL = 3
STEM = 4
SPIKE = 5  # a wheat ear (paper 000's third class)
LEAF_BASE = 10  # leaf i has label LEAF_BASE + i

NAMES = {BACKGROUND: "background", TURNTABLE: "turntable", POT: "pot", SOIL: "soil", STEM: "stem", SPIKE: "spike"}


def leaf(i: int) -> int:
    return LEAF_BASE + i


def is_plant(labels):
    """Stem, spike or leaf pixels (works on numpy arrays and ints)."""
    return (labels == STEM) | (labels == SPIKE) | (labels >= LEAF_BASE)


def is_leaf(labels):
    return labels >= LEAF_BASE
