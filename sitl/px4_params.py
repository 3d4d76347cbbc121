"""The PX4 parameters the mock autopilot exposes, with PX4's defaults.

Why a table from a recording: the defaults in ``data/px4_params.csv`` were
read off a fresh real PX4 SITL (SIH), so a client that reads
``MIS_TAKEOFF_ALT`` or ``COM_OF_LOSS_T`` gets what PX4 would say.  The few
extra parameters below are ones PX4 has too and the mock's behaviour depends
on (``SYS_AUTOSTART``, ``COM_SPOOLUP_TIME``...).  Values set by a client are
kept for the run, like PX4 keeps them until reboot (no persistence to disk).

PX4 sends INT32 parameters bytewise-encoded in PARAM_VALUE's float field
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): ``flightstack.param_encoding``.
"""

from __future__ import annotations

import csv
import math
import threading
from dataclasses import dataclass
from importlib import resources

from flightstack.param_encoding import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
)

# Parameters PX4 has that are not in the recording but that the mock uses.
_EXTRA_PARAMS: tuple[tuple[str, float, int], ...] = (
    ("SYS_AUTOSTART", 10040, MAV_PARAM_TYPE_INT32),
    ("COM_SPOOLUP_TIME", 1.0, MAV_PARAM_TYPE_REAL32),
    ("RTL_CONE_ANG", 45, MAV_PARAM_TYPE_INT32),
    ("RTL_MIN_DIST", 10.0, MAV_PARAM_TYPE_REAL32),
    ("RTL_TYPE", 0, MAV_PARAM_TYPE_INT32),
    ("MPC_YAW_MODE", 0, MAV_PARAM_TYPE_INT32),
    ("MIS_TAKEOFF_REQ", 0, MAV_PARAM_TYPE_INT32),
    ("COM_POS_FS_DELAY", 1, MAV_PARAM_TYPE_INT32),
    ("SIH_MASS", 1.0, MAV_PARAM_TYPE_REAL32),
    ("SIH_KDV", 1.0, MAV_PARAM_TYPE_REAL32),
    ("SIH_KDW", 0.025, MAV_PARAM_TYPE_REAL32),
    ("SIH_T_MAX", 5.0, MAV_PARAM_TYPE_REAL32),
    ("BAT1_N_CELLS", 4, MAV_PARAM_TYPE_INT32),
    ("BAT1_CAPACITY", 5000.0, MAV_PARAM_TYPE_REAL32),
    ("MAV_COMP_ID", 1, MAV_PARAM_TYPE_INT32),
    ("CAL_BARO0_OFF", 0.0, MAV_PARAM_TYPE_REAL32),
)


@dataclass
class Parameter:
    name: str
    value: float
    param_type: int
    index: int


class ParameterStore:
    """Named, typed parameters; thread-safe because the CLI and tests may read while the loop runs."""

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self._lock = threading.Lock()
        self._params: dict[str, Parameter] = {}
        rows = _load_recorded_defaults()
        for name, value, ptype in rows + list(_EXTRA_PARAMS):
            if name not in self._params:
                self._params[name] = Parameter(name, float(value), ptype, len(self._params))
        self._by_index = sorted(self._params.values(), key=lambda p: p.index)
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __len__(self) -> int:
        return len(self._params)

    def __contains__(self, name: str) -> bool:
        return name in self._params

    def get(self, name: str) -> float:
        """Value of a parameter (KeyError for an unknown name: a bug in the mock, not user input)."""
        with self._lock:
            return self._params[name].value

    def __getitem__(self, name: str) -> float:
        return self.get(name)

    def lookup(self, name: str) -> Parameter | None:
        with self._lock:
            p = self._params.get(name)
            return None if p is None else Parameter(p.name, p.value, p.param_type, p.index)

    def by_index(self, index: int) -> Parameter | None:
        with self._lock:
            if 0 <= index < len(self._by_index):
                p = self._by_index[index]
                return Parameter(p.name, p.value, p.param_type, p.index)
            return None

    def all(self) -> list[Parameter]:
        with self._lock:
            return [Parameter(p.name, p.value, p.param_type, p.index) for p in self._by_index]

    def set(self, name: str, value: float) -> Parameter:
        """Set a parameter; refuses non-finite values (PX4 would keep the old one)."""
        if not math.isfinite(value):
            raise ValueError(f"parameter {name}: value must be finite, got {value}")
        with self._lock:
            p = self._params[name]
            p.value = float(int(value)) if p.param_type == MAV_PARAM_TYPE_INT32 else float(value)
            return Parameter(p.name, p.value, p.param_type, p.index)


def _load_recorded_defaults() -> list[tuple[str, float, int]]:
    text = resources.files("sitl").joinpath("data/px4_params.csv").read_text()
    rows = []
    for row in csv.DictReader(text.splitlines()):
        ptype = MAV_PARAM_TYPE_INT32 if row["type"] == "INT32" else MAV_PARAM_TYPE_REAL32
        rows.append((row["name"], float(row["value"]), ptype))
    return rows
