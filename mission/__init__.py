"""buddydrone mission package: walking routes on OpenStreetMap for a guided walk.

Map loading (``osm_map``), routing and re-planning (``routing``), waypoints
(``waypoints``), turn-by-turn cues and progress (``cues``), exports
(``export``), pictures (``plot``) and the ``buddydrone plan`` command
(``plan_cli``).  See docs/mission.md.
"""
