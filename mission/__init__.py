"""buddydrone mission package: walking routes on OpenStreetMap for a guided walk, and the command line.

Map loading (``osm_map``), routing and re-planning (``routing``), waypoints
(``waypoints``), turn-by-turn cues and progress (``cues``), exports
(``export``), pictures (``plot``), and ``mission.cli``: the ``buddydrone``
command and every subcommand (the top of the package graph; see
docs/architecture.md).  See docs/mission.md.
"""
