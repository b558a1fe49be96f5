"""phenorig device side: drivers, acquisition and the MCAP recorder of the rig computer."""

__version__ = "0.1.0"
