"""What each analysis kind needs from a log beyond its images, checked before any pair is analysed.

A kind whose input is missing stops with one line naming it and how to give it, instead of
analysing with a default in its place: the turntable needs each view's pose (the turntable angle
with the calibration's ``world_from_left``, or a per-pair camera pose), the row each pair's
travelled distance and the head's pose, the seedling the camera's pose or height (its search for
the soil starts from the camera's height above it).
"""

from __future__ import annotations



from protocol import topics

from .logread import LogError

IMPORT_HINT = "`phenorig import --pairs` reads it from the pairs CSV's {column} column"


def pair_records(reader) -> list[dict]:
    """The /rig/pair record of every complete (not dropped) pair, in log order."""
    records = reader.records(topics.PAIR)
    return [records[k] for k in sorted(records) if not records[k].get("dropped")]


def _lacking(records: list[dict], key: str) -> int:
    return sum(1 for r in records if r.get(key) is None)


def check(reader, info, kind: str) -> None:
    """Raise a LogError naming what the kind needs and the log lacks; nothing for a log that has it."""
    calib = info.calibration
    records = pair_records(reader)
    n = len(records)
    if n == 0:
        return  # the analysis itself says the log has no complete pair
    where = f"{reader.path}:"
    posed = n - _lacking(records, "world_from_left")
    if kind == "multiview":
        missing = max(n - posed, _lacking(records, "world_from_right"))
        if missing:
            raise LogError(f"{where} {missing} of {n} pairs lack world_from_left / world_from_right poses; a multiview "
                           "analysis places every view by its own pose (phenorig import --romi records them, "
                           f"{IMPORT_HINT.format(column='world_from_left and world_from_right')})")
        return
    if kind != "turntable" and (posed or n - _lacking(records, "world_from_right")):
        raise LogError(f"{where} per-pair camera poses (world_from_left / world_from_right) are used by the turntable "
                       f"analysis only, not by the {kind} analysis: import the pairs without them (the calibration's "
                       "world_from_left, R and T hold for every pair)")
    if kind == "turntable":
        if 0 < posed < n:
            raise LogError(f"{where} {n - posed} of {n} pairs have no world_from_left pose: give a pose for every "
                           f"pair or for none ({IMPORT_HINT.format(column='world_from_left')})")
        if posed == 0 and calib.world_from_left is None:
            raise LogError(f"{where} a turntable analysis needs the camera's pose over the turntable: the calibration "
                           "has no world_from_left and the pairs no pose (give world_from_left in calibration.json, "
                           f"or per pair: {IMPORT_HINT.format(column='world_from_left')})")
        missing = _lacking(records, "turntable_angle_rad")
        if posed == 0 and n > 1 and missing:
            raise LogError(f"{where} {missing} of {n} pairs have no turntable angle, so the views cannot be merged "
                           f"(give each view's angle or pose: {IMPORT_HINT.format(column='turntable_angle_deg')}, "
                           "or world_from_left)")
    elif kind == "row":
        if calib.world_from_left is None:
            raise LogError(f"{where} a row analysis needs the head's pose above the row: the calibration has no "
                           "world_from_left (x along the travel, z up, metres; give it in calibration.json)")
        missing = _lacking(records, "distance_m")
        if n > 1 and missing:
            raise LogError(f"{where} {missing} of {n} pairs have no travelled distance, so they cannot be placed "
                           f"along the row ({IMPORT_HINT.format(column='distance_m')}; a rig records it in "
                           "distance mode)")
    elif kind == "seedling":
        if calib.world_from_left is None and calib.camera_height_m is None:
            raise LogError(f"{where} a seedling analysis needs the camera's pose or height above the ground: the "
                           "calibration has neither world_from_left nor camera_height_m (give one in "
                           "calibration.json)")
