"""Every error the mission package raises on bad input, in one place.

Why typed errors: the CLI turns each kind into its own exit code and a
one-line message, and library users (the guided-walk manager, tests) can tell
"the map is broken" from "the VIP is off the map" from "the road network has
no way through" without parsing strings.
"""

from __future__ import annotations


class MissionError(Exception):
    """Base class for errors a user of the mission package can act on."""


class MapLoadError(MissionError):
    """The map could not be loaded: missing file, corrupt OSM XML, no walkable way, offline download."""


class InvalidCoordinateError(MissionError, ValueError):
    """A latitude/longitude (or radius, spacing, altitude) is not finite or out of range."""


class PointOffMapError(MissionError):
    """A point is farther than the allowed snapping distance from every walkable way."""


class NoRouteError(MissionError):
    """Start and destination are on the map, but no walkable path joins them (blocked or disconnected)."""


class CameraError(MissionError, ValueError):
    """The camera cannot be opened or gives no frame (mission.camera_source): the message names the source and why."""
