"""``buddydrone plan`` end to end: the demo, exports, closures, and an exit code for every bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mission.cli import main

from .conftest import NELSON_LANE, NELSON_STREET_BRIDGE


@pytest.fixture(autouse=True)
def private_cache(map_cache_dir, monkeypatch):
    monkeypatch.setenv("BUDDYDRONE_CACHE_DIR", str(map_cache_dir))


def test_no_arguments_plans_the_demo_route(capsys):
    assert main(["plan"]) == 0
    out = capsys.readouterr().out
    assert "Demo route on embedded Aberdeen city centre map" in out
    assert "Turn left onto Gallowgate" in out
    assert "turns" in out and "min at 1.2 m/s" in out
    assert "© OpenStreetMap contributors" in out


def test_closure_exports_and_picture(tmp_path, capsys):
    files = {k: tmp_path / f"route.{k}" for k in ("geojson", "plan", "gpx", "png", "json")}
    code = main([
        "plan", "--from", "57.147814,-2.102293", "--to", "57.154677,-2.091661",
        "--block", "57.150801,-2.094485", "--replan-from", "57.1486,-2.0986", "--cost", "walkable", "--rtl",
        "--out", str(files["geojson"]), "--plan", str(files["plan"]), "--gpx", str(files["gpx"]),
        "--png", str(files["png"]), "--json", str(files["json"]),
    ])
    assert code == 0
    out = capsys.readouterr().out
    assert "walkability cost" in out and "re-planned from the VIP's position" in out
    summary = json.loads(files["json"].read_text())
    assert summary["closures"][0]["edges_closed"] > 0
    assert summary["length_m"] > 0 and summary["cost"] >= summary["length_m"]
    kinds = {f["properties"]["kind"] for f in json.loads(files["geojson"].read_text())["features"]}
    assert {"route", "original_route", "blocked", "waypoint", "cue"} <= kinds
    plan = json.loads(files["plan"].read_text())
    assert plan["mission"]["items"][-1]["command"] == 20
    assert files["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert files["gpx"].read_text().count("<rtept") == summary["waypoints"]


def _run_cli(args, capsys):
    code = main(["plan", *args])
    return code, capsys.readouterr().err


@pytest.mark.parametrize(
    "args",
    [
        ["--from", "91,0", "--to", "57.15,-2.09"],
        ["--from", "57.15", "--to", "57.15,-2.09"],
        ["--from", "abc,def", "--to", "57.15,-2.09"],
        ["--from", "nan,1", "--to", "57.15,-2.09"],
        ["--block", "57.15,-2.09,-5"],
        ["--spacing", "0"],
        ["--cost", "fastest"],
    ],
)
def test_malformed_arguments_exit_2(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["plan", *args])
    assert exc.value.code == 2
    assert "Traceback" not in capsys.readouterr().err


def test_only_one_endpoint_exits_2(capsys):
    code, err = _run_cli(["--from", "57.15,-2.09"], capsys)
    assert code == 2 and "both --from and --to" in err


def test_point_off_the_map_exits_2(capsys):
    code, err = _run_cli(["--from", "0,0", "--to", "57.154677,-2.091661"], capsys)
    assert code == 2
    assert "from every open walkable way" in err and len(err.strip().splitlines()) == 1


def test_missing_map_file_exits_3(tmp_path, capsys):
    code, err = _run_cli(["--map", str(tmp_path / "missing.osm"), "--from", "57.15,-2.09", "--to", "57.151,-2.09"], capsys)
    assert code == 3 and "not found" in err


def test_corrupt_map_file_exits_3(tmp_path, capsys):
    broken = tmp_path / "broken.osm"
    broken.write_text("<osm><way id='1'><nd ref=")
    code, err = _run_cli(["--map", str(broken), "--from", "57.15,-2.09", "--to", "57.151,-2.09"], capsys)
    assert code == 3 and "cannot parse OSM XML" in err


def test_unwritable_output_exits_3(tmp_path, capsys):
    code, err = _run_cli(["--out", str(tmp_path / "no" / "such" / "dir" / "r.geojson")], capsys)
    assert code == 3 and "cannot write GeoJSON" in err


def test_no_path_exits_4(capsys):
    bridge = ",".join(str(v) for v in NELSON_STREET_BRIDGE)
    code, err = _run_cli(["--from", "57.147814,-2.102293", "--to", ",".join(map(str, NELSON_LANE)), "--block", f"{bridge},1"], capsys)
    assert code == 4 and "no walkable route" in err


def test_console_script_prints_one_line_not_a_traceback(map_cache_dir):
    env = {**os.environ, "BUDDYDRONE_CACHE_DIR": str(map_cache_dir)}
    result = subprocess.run(
        [sys.executable, "-m", "mission", "plan", "--from", "0,0", "--to", "57.154677,-2.091661"],
        capture_output=True, text=True, env=env, timeout=120, cwd=Path(__file__).resolve().parents[2],
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert result.stderr.startswith("buddydrone plan: error:")


def test_download_when_offline_exits_3(tmp_path, capsys, monkeypatch):
    import osmnx as ox

    monkeypatch.setattr(ox.settings, "nominatim_url", "http://127.0.0.1:9/")
    monkeypatch.setattr(ox.settings, "overpass_url", "http://127.0.0.1:9/api")
    code, err = _run_cli(["--place", "Old Aberdeen, Scotland", "--from", "57.16,-2.10", "--to", "57.165,-2.10", "--cache-dir", str(tmp_path)], capsys)
    assert code == 3 and "offline" in err
