"""QGroundControl ``.plan`` files (JSON), following QGC's documented Plan File Format.

Why we write it: a user inspects and edits the drone's mission in QGC before
any flight.  Top level: fileType "Plan", version 1, groundStation, mission
(version 2, firmwareType 12 = PX4, vehicleType 2 = quadrotor, cruiseSpeed,
hoverSpeed, items, plannedHomePosition [lat, lon, alt AMSL]), geoFence and
rallyPoints.  Each item is a SimpleItem with the MAV_CMD, its frame and the
seven params; QGC writes NaN params as null, so do we.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20.common import MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_RELATIVE_ALT

from flightstack.mission_items import (
    MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MissionItem,
)
from mission.osm_map import OSM_ATTRIBUTION

QGC_FIRMWARE_PX4 = 12
QGC_VEHICLE_QUADROTOR = 2
QGC_ALTITUDE_MODE_RELATIVE = 1
# QGC stores the float frames; MISSION_ITEM_INT uses the _INT twins.
_PLAN_FRAME = {MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_INT: MAV_FRAME_GLOBAL}


def _json_number(value: float) -> float | None:
    return None if not math.isfinite(value) else float(value)


def _plan_item(item: MissionItem, jump_id: int) -> dict[str, Any]:
    frame = _PLAN_FRAME.get(item.frame, item.frame)
    positional = item.frame in _PLAN_FRAME
    params = [item.param1, item.param2, item.param3, item.param4]
    params += [item.latitude_deg, item.longitude_deg, item.z] if positional else [0.0, 0.0, 0.0]
    entry: dict[str, Any] = {
        "autoContinue": bool(item.autocontinue),
        "command": int(item.command),
        "doJumpId": jump_id,
        "frame": int(frame),
        "params": [_json_number(p) for p in params],
        "type": "SimpleItem",
    }
    if positional:
        entry.update({"AMSLAltAboveTerrain": None, "Altitude": float(item.z), "AltitudeMode": QGC_ALTITUDE_MODE_RELATIVE})
    return entry


def qgc_plan(
    items: list[MissionItem],
    home_latitude_deg: float,
    home_longitude_deg: float,
    home_altitude_amsl_m: float = 0.0,
    cruise_speed_m_s: float = 1.0,
    hover_speed_m_s: float = 1.0,
) -> dict[str, Any]:
    """The .plan document (a dict ready for json.dump) for a list of mission items."""
    if not items:
        raise ValueError("a QGC plan needs at least one mission item")
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "buddydrone",
        "mission": {
            "version": 2,
            "firmwareType": QGC_FIRMWARE_PX4,
            "vehicleType": QGC_VEHICLE_QUADROTOR,
            "globalPlanAltitudeMode": QGC_ALTITUDE_MODE_RELATIVE,
            "cruiseSpeed": float(cruise_speed_m_s),
            "hoverSpeed": float(hover_speed_m_s),
            "items": [_plan_item(item, i + 1) for i, item in enumerate(items)],
            "plannedHomePosition": [float(home_latitude_deg), float(home_longitude_deg), float(home_altitude_amsl_m)],
        },
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "attribution": f"Route from OpenStreetMap data, {OSM_ATTRIBUTION} (ODbL)",
    }


def write_qgc_plan(path: str | Path, plan: dict[str, Any]) -> Path:
    """Write a plan as JSON (no NaN: QGC's JSON reader rejects it)."""
    path = Path(path)
    path.write_text(json.dumps(plan, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path
