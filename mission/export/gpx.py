"""GPX 1.1 of a route: a <rte> of waypoints (with the cues as names) and a <trk> of the full shape.

Why the standard library: GPX is a small, fixed XML schema; ElementTree
writes it correctly (escaping included) without another dependency.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from mission.cues import Cue
from mission.osm_map import OSM_ATTRIBUTION
from mission.routing import Route
from mission.waypoints import Waypoints

GPX_NAMESPACE = "http://www.topografix.com/GPX/1/1"


def route_gpx(route: Route, waypoints: Waypoints, cues: list[Cue] | None = None, name: str = "buddydrone route") -> ET.ElementTree:
    """The GPX document as an ElementTree."""
    ET.register_namespace("", GPX_NAMESPACE)
    ns = f"{{{GPX_NAMESPACE}}}"
    root = ET.Element(f"{ns}gpx", {"version": "1.1", "creator": "buddydrone"})
    metadata = ET.SubElement(root, f"{ns}metadata")
    ET.SubElement(metadata, f"{ns}name").text = name
    ET.SubElement(metadata, f"{ns}desc").text = f"{route.length_m:.0f} m walking route ({route.cost_model} cost). Map data {OSM_ATTRIBUTION}."
    copyright_el = ET.SubElement(metadata, f"{ns}copyright", {"author": "OpenStreetMap contributors"})
    ET.SubElement(copyright_el, f"{ns}license").text = "https://opendatacommons.org/licenses/odbl/1-0/"
    for cue in cues or []:
        wpt = ET.SubElement(root, f"{ns}wpt", {"lat": f"{cue.latitude_deg:.8f}", "lon": f"{cue.longitude_deg:.8f}"})
        ET.SubElement(wpt, f"{ns}name").text = cue.text()
        ET.SubElement(wpt, f"{ns}type").text = "cue"
    rte = ET.SubElement(root, f"{ns}rte")
    ET.SubElement(rte, f"{ns}name").text = name
    for i, (lat, lon) in enumerate(zip(waypoints.latitudes_deg, waypoints.longitudes_deg)):
        point = ET.SubElement(rte, f"{ns}rtept", {"lat": f"{lat:.8f}", "lon": f"{lon:.8f}"})
        ET.SubElement(point, f"{ns}name").text = f"WP{i}"
    trk = ET.SubElement(root, f"{ns}trk")
    ET.SubElement(trk, f"{ns}name").text = name
    segment = ET.SubElement(trk, f"{ns}trkseg")
    for lat, lon in zip(route.latitudes_deg, route.longitudes_deg):
        ET.SubElement(segment, f"{ns}trkpt", {"lat": f"{lat:.8f}", "lon": f"{lon:.8f}"})
    tree = ET.ElementTree(root)
    ET.indent(tree)
    return tree


def write_gpx(path: str | Path, tree: ET.ElementTree) -> Path:
    path = Path(path)
    tree.write(path, encoding="utf-8", xml_declaration=True)
    return path
