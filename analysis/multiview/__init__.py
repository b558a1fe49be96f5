"""The multiview analysis: one camera moved around the plant (a ROMI scan), each view at its own pose.

``views`` reads the views and their plant masks from a log; ``carve`` reconstructs the plant as a visual hull;
``skeleton`` turns the carved voxels into a tree of nodes; ``organs`` finds the main stem and the organs along it
and measures them; ``plant_traits`` runs the turntable's plant and leaf traits on the carved plant;
``analyze`` runs a log; ``settings`` holds the settings; ``score`` compares organ sequences with
hand measurements (evaluation only).
"""
