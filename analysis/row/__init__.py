"""The row analysis (papers 001 and 002): side-view pairs along a maize row, traits per plant and per leaf.

``analyze`` runs a pass (``phenorig analyze`` of a row log); ``pair`` measures one stereo pair, ``keypoints``
finds the leaves' C-M-S keypoints in it, ``voxels`` holds the steps on its voxel cloud, ``selection`` tracks
the plants over the pairs and chooses their traits, ``geometry`` the lines, planes and traits' geometry, and
``truth`` scores a pass against the simulator's truth afterwards.
"""
