"""Route exports: GeoJSON, QGroundControl .plan, GPX and MAVLink mission items.

Every file export carries the OpenStreetMap attribution, because a route is a
Produced Work of the ODbL-licensed map.
"""

from mission.export.geojson import route_geojson, write_geojson
from mission.export.gpx import route_gpx, write_gpx
from mission.export.mavlink import mission_items, route_mission_items
from mission.export.qgc_plan import qgc_plan, write_qgc_plan

__all__ = ["mission_items", "route_mission_items", "qgc_plan", "route_geojson", "route_gpx", "write_geojson", "write_gpx", "write_qgc_plan"]
