"""The seedling analysis (paper 003): potted seedlings from above, traits per plant and per leaf.

``analyze`` runs a log; ``pair`` measures one pair; ``masks`` makes its leaf masks; ``settings`` holds the
settings. The shape traits are analysis/leaf_shape.py's, the shape classes analysis/shape_classifier.py's.
"""
