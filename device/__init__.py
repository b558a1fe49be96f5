"""phenorig device side, the rig computer's software, by job.

- `rig/`: the rig and its parts: the configuration, the part registry (`rig/parts/`), opening every
  device (`Rig`), the twins (`SimRig`) and `phenorig doctor`; the parts' drivers are in `drivers/`
  and `cameras/`.
- `acquisition/`: the acquisition engine (trigger modes, pairing, light, auto-exposure), the MCAP
  recorder and `phenorig scan`.
- `logger/`: the headless logger service and its control endpoint.
- `logtools.py`: `phenorig info` and `recover` (the base install); `firmware/`: the trigger controller's.
"""

__version__ = "0.1.0"
