"""Acquisition: trigger modes, frame pairing with drop accounting, the light, the engine that runs a session,
the crash-safe MCAP recorder it writes to (`recorder`) and one session from the command line (`scan`)."""

from .engine import AcquisitionEngine
from .light import StrobeTimingError, check_strobe
from .pairing import Drop, Pair, Pairer

__all__ = ["AcquisitionEngine", "Drop", "Pair", "Pairer", "StrobeTimingError", "check_strobe"]
