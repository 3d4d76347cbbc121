"""Walking networks from OpenStreetMap: from an OSM XML file, or downloaded when online.

Why a filter of our own before building the graph: ``osmnx.graph_from_xml``
turns *every* way in the file into edges, buildings and fences included, so a
route could cut through a building.  We load the raw ways unsimplified, keep
only the ways that pass osmnx's own "walk" network filter (the same rule its
downloaders send to Overpass), and only then simplify.  Edges are
bidirectional: a pedestrian may walk a one-way street both ways.

Tagged nodes (crossings, kerbs) survive the simplification: osmnx keeps the
node tags in :data:`EXTRA_NODE_TAGS`, and a node that the simplification
merges into an edge is recorded on that edge (``tagged_nodes``, JSON), so a
route along the edge still meets it (:mod:`mission.route_features`).

The result is cached as GraphML (keyed by the file's SHA-256), so the second
load of a map skips the XML parse and the simplification.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
import socket
import tempfile
from collections.abc import Iterator, Mapping
from importlib.metadata import version as package_version
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import networkx as nx
import osmnx as ox

from mission.errors import InvalidCoordinateError, MapLoadError
from mission.geodesy import check_lat_lon

log = logging.getLogger(__name__)

DATA_DIR = Path(__file__).resolve().parent / "data"
DEFAULT_MAP_PATH = DATA_DIR / "aberdeen-city-centre.osm.gz"
"""The embedded map: Aberdeen city centre (pedestrian streets, steps, sidewalk tags). ODbL, see data/OSM-NOTICE.md."""

OSM_ATTRIBUTION = "© OpenStreetMap contributors"
OSM_LICENCE = "ODbL 1.0, https://www.openstreetmap.org/copyright"

# Bump when the filter or the simplification changes, so old caches are not reused.
_GRAPH_FORMAT_VERSION = "walk-2"  # walk-2: node tags and the edges' tagged_nodes

EXTRA_WAY_TAGS: tuple[str, ...] = (
    "foot", "sidewalk", "sidewalk:both", "sidewalk:left", "sidewalk:right",
    "footway", "crossing", "surface", "incline", "lit",
    # route features (mission.route_features): steps and crossing ways
    "step_count", "handrail", "handrail:left", "handrail:right", "handrail:center", "ramp",
    "crossing_ref", "crossing:island", "crossing:signals", "crossing:markings", "tactile_paving", "kerb",
)
"""OSM way tags we keep beside osmnx's defaults: the walk filter, the walkability cost and the route features read them."""

EXTRA_NODE_TAGS: tuple[str, ...] = (
    "crossing", "crossing_ref", "crossing:island", "crossing:signals", "crossing:markings",
    "kerb", "kerb:height", "barrier", "tactile_paving",
    "traffic_signals:sound", "traffic_signals:vibration", "button_operated",
)
"""OSM node tags we keep beside osmnx's defaults (``highway`` among them): crossings and kerbs."""

TAGGED_NODES_ATTR = "tagged_nodes"
"""Edge attribute: JSON list of ``[osm_id, lat_deg, lon_deg, {tag: value}]`` for the feature nodes
the simplification merged into the edge, in the edge's direction (its end nodes keep their own tags)."""

# osmnx 2.x "walk" filter (osmnx._overpass._get_network_filter), as (tag, regex) pairs
# that must NOT match; a way also needs a highway tag.  Overpass `!~` is an
# unanchored regex, so we use re.search as Overpass does.
WALK_EXCLUDE: tuple[tuple[str, str], ...] = (
    ("area", "yes"),
    ("access", "private"),
    ("highway", "abandoned|bus_guideway|construction|cycleway|motor|no|planned|platform|proposed|raceway|razed|rest_area|services"),
    ("foot", "no"),
    ("service", "private"),
    ("sidewalk", "separate"),
    ("sidewalk:both", "separate"),
    ("sidewalk:left", "separate"),
    ("sidewalk:right", "separate"),
)


def tag_values(value: Any) -> list[str]:
    """An edge attribute as a list of strings (simplified edges may carry lists, GraphML stores them as text)."""
    if value is None:
        return []
    if isinstance(value, (list, tuple, set)):
        return [str(v) for v in value]
    text = str(value)
    if text.startswith("[") and text.endswith("]"):
        import ast

        with contextlib.suppress(ValueError, SyntaxError):
            parsed = ast.literal_eval(text)
            if isinstance(parsed, (list, tuple)):
                return [str(v) for v in parsed]
    return [text]


def is_walkable(tags: Mapping[str, Any]) -> bool:
    """True when a way's tags pass osmnx's "walk" network filter."""
    if not tag_values(tags.get("highway")):
        return False
    for key, pattern in WALK_EXCLUDE:
        for value in tag_values(tags.get(key)):
            if re.search(pattern, value):
                return False
    return True


def default_cache_dir() -> Path:
    """Where GraphML caches live: $BUDDYDRONE_CACHE_DIR, else $XDG_CACHE_HOME/buddydrone/maps, else ~/.cache/buddydrone/maps."""
    explicit = os.environ.get("BUDDYDRONE_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "buddydrone" / "maps"


def is_feature_node(tags: Mapping[str, Any]) -> bool:
    """True for an OSM node a walker must be told about: a crossing (``highway=crossing``, ``crossing=*``) or a kerb."""
    highways = tag_values(tags.get("highway"))
    return ("crossing" in highways or bool(tag_values(tags.get("crossing"))) or bool(tag_values(tags.get("kerb")))
            or "kerb" in tag_values(tags.get("barrier")))


def node_tags(data: Mapping[str, Any]) -> dict[str, str]:
    """The OSM tags of a graph node's attributes (``highway`` and :data:`EXTRA_NODE_TAGS`), as strings."""
    out: dict[str, str] = {}
    for key in ("highway", *EXTRA_NODE_TAGS):
        value = data.get(key)
        if value is None or (isinstance(value, float) and value != value):  # NaN: a GeoDataFrame's missing value
            continue
        out[key] = str(value)
    return out


@contextlib.contextmanager
def _extra_tags() -> Iterator[None]:
    """Temporarily widen osmnx's kept way and node tags (module-level settings) and restore them afterwards."""
    saved_way, saved_node = list(ox.settings.useful_tags_way), list(ox.settings.useful_tags_node)
    ox.settings.useful_tags_way = list(dict.fromkeys(saved_way + list(EXTRA_WAY_TAGS)))
    ox.settings.useful_tags_node = list(dict.fromkeys(saved_node + list(EXTRA_NODE_TAGS)))
    try:
        yield
    finally:
        ox.settings.useful_tags_way = saved_way
        ox.settings.useful_tags_node = saved_node


def _record_merged_feature_nodes(raw: nx.MultiDiGraph, graph: nx.MultiDiGraph) -> None:
    """Put the feature nodes that the simplification merged into an edge on that edge (``tagged_nodes``), in order."""
    for _, _, data in graph.edges(data=True):
        merged = data.pop("merged_edges", None)
        if not merged:
            continue
        interior = [v for _, v in merged[:-1]]  # the path's nodes between its two ends
        found = []
        for n in interior:
            tags = node_tags(raw.nodes[n])
            if is_feature_node(tags):
                found.append([int(n), float(raw.nodes[n]["y"]), float(raw.nodes[n]["x"]), tags])
        if found:
            data[TAGGED_NODES_ATTR] = json.dumps(found, separators=(",", ":"))


def _finish_walk_graph(raw: nx.MultiDiGraph, origin: str) -> nx.MultiDiGraph:
    """Drop non-walkable edges and the nodes they leave behind, keep the largest component, simplify."""
    drop = [(u, v, k) for u, v, k, data in raw.edges(keys=True, data=True) if not is_walkable(data)]
    raw.remove_edges_from(drop)
    raw.remove_nodes_from([n for n in list(raw.nodes) if raw.degree(n) == 0])
    if raw.number_of_edges() == 0:
        raise MapLoadError(f"{origin}: the map has no walkable ways (no highway=* way that pedestrians may use)")
    component = ox.truncate.largest_component(raw, strongly=False)
    # Keep a node wherever the street name or type changes, so each edge has one name for cues, and
    # where a footway becomes a crossing (footway=sidewalk|crossing), so a crossing way starts where it starts.
    graph = ox.simplify_graph(component, edge_attrs_differ=["name", "highway", "footway"], track_merged=True)
    _record_merged_feature_nodes(component, graph)
    graph.graph["source"] = origin
    graph.graph["attribution"] = OSM_ATTRIBUTION
    return graph


def _file_key(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    digest.update(f"{_GRAPH_FORMAT_VERSION}|osmnx {package_version('osmnx')}".encode())
    return digest.hexdigest()[:20]


def _save_cache(graph: nx.MultiDiGraph, cache_path: Path) -> None:
    """Write GraphML atomically (temp file + rename) so a crash never leaves a half cache."""
    try:
        cache_path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=cache_path.parent, suffix=".tmp", delete=False) as tmp:
            tmp_path = Path(tmp.name)
        ox.save_graphml(graph, tmp_path)
        tmp_path.replace(cache_path)
    except OSError as exc:  # a read-only cache dir must not stop planning
        log.warning("could not write map cache %s: %s", cache_path, exc)


def _load_cache(cache_path: Path) -> nx.MultiDiGraph | None:
    if not cache_path.is_file():
        return None
    try:
        graph = ox.load_graphml(cache_path)
    except Exception as exc:  # noqa: BLE001 - a broken cache is rebuilt, never fatal
        log.warning("ignoring unreadable map cache %s: %s", cache_path, exc)
        return None
    if graph.number_of_edges() == 0:
        return None
    return graph


def load_walk_graph(
    map_path: str | Path | None = None,
    *,
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
) -> nx.MultiDiGraph:
    """Load the walking network of an OSM XML file (.osm, .osm.gz, .osm.bz2).

    ``map_path`` None loads the embedded Aberdeen extract.  Returns an osmnx
    MultiDiGraph in WGS84 (node ``y``/``x`` in degrees, edge ``length`` in
    metres, ``geometry`` on simplified edges).  Raises :class:`MapLoadError`
    for a missing, unreadable or corrupt file, or one without walkable ways.
    """
    path = Path(map_path) if map_path is not None else DEFAULT_MAP_PATH
    if not path.exists():
        raise MapLoadError(f"map file not found: {path}")
    if not path.is_file():
        raise MapLoadError(f"map path is not a file: {path}")
    try:
        key = _file_key(path)
    except OSError as exc:
        raise MapLoadError(f"cannot read map file {path}: {exc.strerror or exc}") from exc
    cache_path = Path(cache_dir or default_cache_dir()) / f"{path.name.split('.')[0]}-{key}.graphml"
    if use_cache:
        cached = _load_cache(cache_path)
        if cached is not None:
            log.info("loaded walking graph from cache %s", cache_path)
            return cached
    try:
        with _extra_tags():
            raw = ox.graph_from_xml(path, bidirectional=True, simplify=False, retain_all=True)
    except MapLoadError:
        raise
    except Exception as exc:  # noqa: BLE001 - XML, gzip, bz2 and osmnx errors all mean "corrupt map"
        raise MapLoadError(f"cannot parse OSM XML in {path}: {type(exc).__name__}: {exc}") from exc
    graph = _finish_walk_graph(raw, path.name)
    if use_cache:
        _save_cache(graph, cache_path)
    return graph


def _require_reachable(url: str, timeout_s: float = 5.0) -> None:
    """Fail fast when a server cannot be reached: osmnx would otherwise wait a minute before its first try."""
    parts = urlsplit(url)
    port = parts.port or (443 if parts.scheme == "https" else 80)
    try:
        with socket.create_connection((parts.hostname or "", port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise MapLoadError(f"cannot reach {parts.hostname}:{port} to download the map (offline?): {exc}") from exc


def download_walk_graph(
    *,
    place: str | None = None,
    address: str | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    radius_m: float = 1000.0,
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
) -> nx.MultiDiGraph:
    """Download a walking network with osmnx (needs the internet), cached as GraphML.

    Give exactly one of ``place`` (a geocodable area, e.g. "Old Aberdeen,
    Scotland"), ``address`` (a point, with ``radius_m`` around it) or ``bbox``
    as (west_deg, south_deg, east_deg, north_deg).  Raises
    :class:`MapLoadError` when offline or when the query finds nothing.
    """
    given = [q for q in (place, address, bbox) if q is not None]
    if len(given) != 1:
        raise MapLoadError("give exactly one of place, address or bbox to download a map")
    if bbox is not None:
        west, south, east, north = (float(v) for v in bbox)
        check_lat_lon(south, west, "bbox south-west corner")
        check_lat_lon(north, east, "bbox north-east corner")
        if not (west < east and south < north):
            raise InvalidCoordinateError("bbox must be west,south,east,north with west < east and south < north")
        query = f"bbox:{west},{south},{east},{north}"
    elif address is not None:
        if not (radius_m > 0 and radius_m < 20_000):
            raise InvalidCoordinateError(f"download radius must be in (0, 20000) m, got {radius_m}")
        query = f"address:{address}|{radius_m}"
    else:
        query = f"place:{place}"
    key = hashlib.sha256(f"{query}|{_GRAPH_FORMAT_VERSION}".encode()).hexdigest()[:20]
    root = Path(cache_dir or default_cache_dir())
    cache_path = root / f"download-{key}.graphml"
    if use_cache:
        cached = _load_cache(cache_path)
        if cached is not None:
            return cached
    if bbox is None:
        _require_reachable(ox.settings.nominatim_url)
    _require_reachable(ox.settings.overpass_url)
    saved_cache_folder = ox.settings.cache_folder
    ox.settings.cache_folder = str(root / "http")
    try:
        with _extra_tags():
            if bbox is not None:
                raw = ox.graph_from_bbox((west, south, east, north), network_type="walk", simplify=False, retain_all=True)
            elif address is not None:
                raw = ox.graph_from_address(address, radius_m, network_type="walk", simplify=False, retain_all=True)
            else:
                raw = ox.graph_from_place(place, network_type="walk", simplify=False, retain_all=True)
    except Exception as exc:  # noqa: BLE001 - network, geocoding and empty-result errors
        raise MapLoadError(f"cannot download the walking network for {query!r} (offline?): {type(exc).__name__}: {exc}") from exc
    finally:
        ox.settings.cache_folder = saved_cache_folder
    graph = _finish_walk_graph(raw, query)
    if use_cache:
        _save_cache(graph, cache_path)
    return graph
