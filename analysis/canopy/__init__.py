"""The canopy analysis (paper 000): nadir pairs over a plot, traits per pair.

``analyze`` runs a log; ``pair`` measures one pair; ``geometry`` holds the footprint, ground, heights, mesh, LAI
and tilt computations; ``settings`` the settings.
"""
