"""bench/scenario_sweep.py's arithmetic (no walks): the seeds it parses, and the paired verdict it prints."""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location("scenario_sweep", Path(__file__).resolve().parents[1] / "bench" / "scenario_sweep.py")
sweep = importlib.util.module_from_spec(_spec)
sys.modules["scenario_sweep"] = sweep  # its dataclasses look their module up
_spec.loader.exec_module(sweep)


def _walk(tree: int, seed: int, collisions: int, ok: bool = True):
    return sweep.WalkResult(tree, seed, ok, ok, collisions, 0.1, 1.0, 1.0, 95.0, 4.0, 40.0)


def test_seeds_are_ranges_and_lists_each_once():
    assert sweep.parse_seeds("0-3,9,2") == [0, 1, 2, 3, 9]
    for bad in ("a", "5-2", "", "-1"):
        with pytest.raises(argparse.ArgumentTypeError):
            sweep.parse_seeds(bad)


def test_a_change_that_halves_the_collisions_on_every_seed_is_outside_the_spread():
    before = [_walk(0, s, c) for s, c in enumerate([2, 3, 2, 4, 2, 3, 2, 2])]
    after = [_walk(1, s, c // 2 - 1) for s, c in enumerate([2, 3, 2, 4, 2, 3, 2, 2])]
    summary = sweep.summarise(before + after, 2, np.random.default_rng(0))
    base, changed = summary["trees"]
    assert base["collisions"] == 20 and changed["collisions"] == 1
    assert math.isclose(base["collisions_per_100m"], 100.0 * 20 / (8 * 95.0))
    lo, hi = base["collisions_per_walk_ci95"]
    assert lo <= base["collisions_per_walk"] <= hi
    paired = summary["paired"][0]
    assert paired["difference_per_walk_ci95"][1] < 0.0 and not paired["within_spread"]


def test_the_same_spread_both_ways_is_within_it_and_a_failed_walk_is_counted_apart():
    a = [_walk(0, s, c) for s, c in enumerate([0, 2, 1, 0, 3, 0])]
    b = [_walk(1, s, c) for s, c in enumerate([2, 0, 0, 1, 0, 3])] + [_walk(1, 6, 0, ok=False)]
    summary = sweep.summarise(a + b, 2, np.random.default_rng(0))
    assert summary["paired"][0]["within_spread"]
    assert summary["trees"][1]["walks"] == 6 and summary["trees"][1]["failed"] == 1
