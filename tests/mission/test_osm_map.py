"""Map loading: the walk filter, the embedded map, the GraphML cache, and every broken-map case."""

from __future__ import annotations

import bz2
import gzip
import time
from pathlib import Path

import osmnx as ox
import pytest

from mission.errors import InvalidCoordinateError, MapLoadError
from mission.osm_map import DEFAULT_MAP_PATH, download_walk_graph, is_walkable, load_walk_graph

SHARED_OSM = Path("/work/shared/data/osm")  # the project's data snapshot; the shipped map alone is enough for CI

BUILDING_ONLY_OSM = """<?xml version='1.0' encoding='UTF-8'?>
<osm version="0.6">
  <node id="1" lat="57.15" lon="-2.10"/><node id="2" lat="57.1501" lon="-2.10"/>
  <node id="3" lat="57.1501" lon="-2.0998"/><node id="4" lat="57.15" lon="-2.0998"/>
  <way id="10"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="4"/><nd ref="1"/><tag k="building" v="yes"/></way>
</osm>
"""

FOOTWAY_AND_BUILDING_OSM = """<?xml version='1.0' encoding='UTF-8'?>
<osm version="0.6">
  <node id="1" lat="57.15" lon="-2.10"/><node id="2" lat="57.1505" lon="-2.10"/><node id="3" lat="57.151" lon="-2.10"/>
  <node id="4" lat="57.1505" lon="-2.0995"/><node id="5" lat="57.1506" lon="-2.0995"/>
  <way id="10"><nd ref="1"/><nd ref="2"/><nd ref="3"/><tag k="highway" v="footway"/><tag k="name" v="Test Walk"/></way>
  <way id="11"><nd ref="2"/><nd ref="4"/><nd ref="5"/><nd ref="2"/><tag k="building" v="yes"/></way>
  <way id="12"><nd ref="3"/><nd ref="4"/><tag k="highway" v="motorway"/></way>
</osm>
"""


@pytest.mark.parametrize(
    ("tags", "walkable"),
    [
        ({"highway": "footway"}, True),
        ({"highway": "residential", "sidewalk": "both"}, True),
        ({"highway": "steps"}, True),
        ({"building": "yes"}, False),
        ({"highway": "cycleway"}, False),
        ({"highway": "motorway_link"}, False),
        ({"highway": "footway", "foot": "no"}, False),
        ({"highway": "pedestrian", "area": "yes"}, False),
        ({"highway": "service", "access": "private"}, False),
        ({"highway": "primary", "sidewalk": "separate"}, False),
        ({"highway": ["footway", "cycleway"]}, False),
    ],
)
def test_walk_filter_follows_osmnx_walk_network(tags, walkable):
    assert is_walkable(tags) is walkable


def test_embedded_map_keeps_only_walkable_bidirectional_ways(walk_graph):
    assert walk_graph.number_of_nodes() > 200
    for u, v, data in walk_graph.edges(data=True):
        assert is_walkable(data), data
        assert walk_graph.has_edge(v, u), "every walkable edge can be walked both ways"
    highways = {str(d.get("highway")) for *_, d in walk_graph.edges(data=True)}
    assert {"footway", "steps", "pedestrian"} <= highways
    assert walk_graph.graph["attribution"] == "© OpenStreetMap contributors"


def test_embedded_map_ships_with_its_odbl_notice():
    notice = DEFAULT_MAP_PATH.parent / "OSM-NOTICE.md"
    assert DEFAULT_MAP_PATH.is_file() and notice.is_file()
    text = notice.read_text(encoding="utf-8")
    assert "© OpenStreetMap contributors" in text and "ODbL" in text


def test_buildings_never_become_edges(tmp_path):
    path = tmp_path / "mixed.osm"
    path.write_text(FOOTWAY_AND_BUILDING_OSM)
    graph = load_walk_graph(path, use_cache=False)
    assert {str(d.get("highway")) for *_, d in graph.edges(data=True)} == {"footway"}
    assert set(graph.nodes) == {1, 3}  # node 2 is interstitial once the building ring is gone; 4 and 5 were never walkable
    (edge,) = [d for u, v, d in graph.edges(data=True) if (u, v) == (1, 3)]
    assert edge["name"] == "Test Walk" and edge["length"] == pytest.approx(111.3, abs=0.5)


def test_second_load_comes_from_the_graphml_cache(tmp_path):
    source = tmp_path / "aberdeen.osm.gz"
    source.write_bytes(DEFAULT_MAP_PATH.read_bytes())
    cache = tmp_path / "cache"
    first = load_walk_graph(source, cache_dir=cache)
    cached_files = list(cache.glob("*.graphml"))
    assert len(cached_files) == 1
    second = load_walk_graph(source, cache_dir=cache)
    assert set(first.nodes) == set(second.nodes)
    assert first.number_of_edges() == second.number_of_edges()
    total = sum(d["length"] for *_, d in first.edges(data=True))
    assert sum(d["length"] for *_, d in second.edges(data=True)) == pytest.approx(total, rel=1e-9)


def test_corrupt_cache_is_rebuilt_not_fatal(tmp_path):
    source = tmp_path / "aberdeen.osm.gz"
    source.write_bytes(DEFAULT_MAP_PATH.read_bytes())
    cache = tmp_path / "cache"
    load_walk_graph(source, cache_dir=cache)
    (cache_file,) = cache.glob("*.graphml")
    cache_file.write_text("<graphml>broken")
    graph = load_walk_graph(source, cache_dir=cache)
    assert graph.number_of_edges() > 0


@pytest.mark.parametrize("name", ["jku-linz-campus.osm", "west-oakland.osm.bz2"])
def test_other_real_extracts_load(tmp_path, name):
    if not (SHARED_OSM / name).is_file():
        pytest.skip(f"{name} is not in this checkout's data snapshot")
    graph = load_walk_graph(SHARED_OSM / name, cache_dir=tmp_path)
    assert graph.number_of_edges() > 50


def test_missing_map_file_is_a_map_load_error(tmp_path):
    with pytest.raises(MapLoadError, match="not found"):
        load_walk_graph(tmp_path / "nowhere.osm")


def test_directory_is_not_a_map(tmp_path):
    with pytest.raises(MapLoadError, match="not a file"):
        load_walk_graph(tmp_path)


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("garbage.osm", b"this is not xml <<<"),
        ("truncated.osm", b"<?xml version='1.0'?><osm version='0.6'><node id='1' lat='57.1'"),
        ("broken.osm.gz", b"\x1f\x8b\x08\x00 definitely not gzip"),
        ("empty.osm", b""),
    ],
)
def test_corrupt_osm_is_a_map_load_error(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(MapLoadError):
        load_walk_graph(path, use_cache=False)


def test_truncated_compressed_map_is_a_map_load_error(tmp_path):
    data = gzip.decompress(DEFAULT_MAP_PATH.read_bytes())
    path = tmp_path / "cut.osm.bz2"
    path.write_bytes(bz2.compress(data[: len(data) // 2])[:-100])
    with pytest.raises(MapLoadError):
        load_walk_graph(path, use_cache=False)


def test_map_without_walkable_ways_is_refused(tmp_path):
    path = tmp_path / "buildings.osm"
    path.write_text(BUILDING_ONLY_OSM)
    with pytest.raises(MapLoadError, match="no walkable ways"):
        load_walk_graph(path, use_cache=False)


@pytest.fixture
def offline_osmnx():
    """Point osmnx's geocoder and Overpass at a closed local port: no network is ever used."""
    saved = (ox.settings.nominatim_url, ox.settings.overpass_url, ox.settings.requests_timeout, ox.settings.use_cache)
    ox.settings.nominatim_url = "http://127.0.0.1:9/"
    ox.settings.overpass_url = "http://127.0.0.1:9/api"
    ox.settings.requests_timeout = 2
    ox.settings.use_cache = False
    yield
    ox.settings.nominatim_url, ox.settings.overpass_url, ox.settings.requests_timeout, ox.settings.use_cache = saved


def test_download_when_offline_is_a_clear_map_load_error(tmp_path, offline_osmnx):
    started = time.monotonic()
    with pytest.raises(MapLoadError, match="offline"):
        download_walk_graph(place="Old Aberdeen, Scotland", cache_dir=tmp_path)
    with pytest.raises(MapLoadError, match="offline"):
        download_walk_graph(bbox=(-2.10, 57.15, -2.09, 57.155), cache_dir=tmp_path)
    assert time.monotonic() - started < 60


def test_download_rejects_bad_queries(tmp_path):
    with pytest.raises(MapLoadError, match="exactly one"):
        download_walk_graph(cache_dir=tmp_path)
    with pytest.raises(InvalidCoordinateError):
        download_walk_graph(bbox=(-2.09, 57.15, -2.10, 57.155), cache_dir=tmp_path)
    with pytest.raises(InvalidCoordinateError):
        download_walk_graph(bbox=(-2.10, 95.0, -2.09, 96.0), cache_dir=tmp_path)
