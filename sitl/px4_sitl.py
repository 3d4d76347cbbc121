"""Real PX4 SITL (``../shared/px4-sitl``, SIH quadrotor) as a process: start, wait until ready, stop.

Why here: the mock autopilot is ours, real PX4 is the reference, and tests,
benchmarks and users start the same build the same way. :class:`Px4Sitl`
runs the build's own ``run-px4-sitl`` with a temporary rootfs (so every
start has PX4's defaults), waits for commander's "Ready for takeoff!", and
stops the process by its PID (SIGINT, then SIGKILL), deleting the rootfs.

A copy of the build whose ``bin/px4-*`` command links were flattened into
small text files (a folder copied without symlinks: PX4's startup script
then fails with "px4-param: Permission denied") is run through a private
tree of symlinks to the same binary and scripts, so nothing in the shared,
read-only folder is changed.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Self

from sitl.px4_ports import Px4Ports

log = logging.getLogger("sitl.px4_sitl")

READY_LINE = "Ready for takeoff!"
ARMED_LINE = "Armed by"  # commander: "Armed by external command" (or by RC)
# PX4's health check when a sensor's stream stopped. Arming needs every sensor valid, so this line
# after arming means PX4's own simulator (SIH) stopped feeding it, not anything a MAVLink client sent.
SENSOR_LOST_LINE = "No valid data from"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


class Px4SitlError(RuntimeError):
    """PX4 SITL could not be started or did not become ready."""


def default_build_dir() -> Path | None:
    """The shared build next to the repository (``../shared/px4-sitl``), or ``$BUDDYDRONE_PX4_SITL``; None if absent."""
    env = os.environ.get("BUDDYDRONE_PX4_SITL")
    candidates = [Path(env)] if env else []
    repo = Path(__file__).resolve().parent.parent
    candidates += [repo.parent / "shared" / "px4-sitl", repo / "shared" / "px4-sitl"]
    for path in candidates:
        if (path / "run-px4-sitl").is_file() and (path / "bin" / "px4").is_file():
            return path
    return None


def _links_are_intact(bin_dir: Path) -> bool:
    probe = bin_dir / "px4-param"
    return probe.is_symlink() or (probe.is_file() and os.access(probe, os.X_OK) and probe.stat().st_size > 16)


def runnable_tree(build_dir: Path, scratch: Path) -> Path:
    """``build_dir`` itself if its command links work, else a tree of symlinks under ``scratch`` that does."""
    if _links_are_intact(build_dir / "bin"):
        return build_dir
    tree = scratch / "px4-sitl"
    bin_dir = tree / "bin"
    bin_dir.mkdir(parents=True, exist_ok=True)
    (bin_dir / "px4").symlink_to(build_dir / "bin" / "px4")
    for entry in (build_dir / "bin").iterdir():
        if entry.name == "px4":
            continue
        if entry.name.startswith("px4-") and not entry.name.endswith(".sh"):
            (bin_dir / entry.name).symlink_to("px4")  # PX4 dispatches on argv[0]
        else:
            (bin_dir / entry.name).symlink_to(entry)
    (tree / "etc").symlink_to(build_dir / "etc")
    (tree / "run-px4-sitl").symlink_to(build_dir / "run-px4-sitl")
    return tree


class Px4Sitl:
    """One running real PX4 SITL instance; use as a context manager.

    ``home`` is (latitude_deg, longitude_deg, altitude_m AMSL) of SIH's origin.
    ``output`` keeps PX4's last console lines (for error messages and tests).
    """

    def __init__(self, instance: int = 0, *, home: tuple[float, float, float] | None = None,
                 build_dir: Path | None = None, ready_timeout_s: float = 30.0) -> None:
        if not 0 <= instance <= 9:
            # px4-rc.mavlink: from instance 10 on every instance sends its API link to UDP 14549
            raise Px4SitlError(f"PX4 SITL instance must be within 0-9 (one API port each), got {instance}")
        build = build_dir or default_build_dir()
        if build is None:
            raise Px4SitlError("no PX4 SITL build found (../shared/px4-sitl or $BUDDYDRONE_PX4_SITL)")
        self.build_dir = Path(build)
        self.ports = Px4Ports(instance)
        self.home = home
        self.ready_timeout_s = ready_timeout_s
        self.output: deque[str] = deque(maxlen=400)
        self._proc: subprocess.Popen[str] | None = None
        self._scratch: Path | None = None
        self._ready = threading.Event()
        self._reader: threading.Thread | None = None
        self._armed_once = False
        self.sensor_lost_in_flight: str | None = None  # PX4's first "No valid data from ..." after arming

    @property
    def instance(self) -> int:
        return self.ports.instance

    @property
    def rootfs(self) -> Path | None:
        return None if self._scratch is None else self._scratch / "rootfs"

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self) -> Self:
        """Start PX4 and block until it printed "Ready for takeoff!" (else :class:`Px4SitlError`)."""
        self._scratch = Path(tempfile.mkdtemp(prefix=f"buddydrone-px4-{self.instance}-"))
        tree = runnable_tree(self.build_dir, self._scratch)
        cmd = [str(tree / "run-px4-sitl"), "--instance", str(self.instance), "--rootfs", str(self.rootfs)]
        if self.home is not None:
            lat, lon, alt = self.home
            cmd += ["--home", f"{lat:.7f},{lon:.7f},{alt:.2f}"]
        log.info("starting PX4 SITL: %s", " ".join(cmd))
        self._proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True, errors="replace",
                                      start_new_session=True)
        self._reader = threading.Thread(target=self._read_output, name=f"px4-sitl-{self.instance}", daemon=True)
        self._reader.start()
        deadline = time.monotonic() + self.ready_timeout_s
        while not self._ready.wait(0.05):
            if not self.running() or time.monotonic() > deadline:
                tail = "\n".join(list(self.output)[-15:])
                self.stop()
                raise Px4SitlError(f"PX4 SITL instance {self.instance} did not become ready:\n{tail}")
        return self

    def stop(self) -> None:
        """SIGINT (PX4 exits within a second or two), SIGKILL if it does not; the rootfs is deleted."""
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            for sig, wait_s in ((signal.SIGINT, 5.0), (signal.SIGKILL, 5.0)):
                try:
                    os.killpg(proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    proc.wait(wait_s)
                    break
                except subprocess.TimeoutExpired:
                    continue
        if self._reader is not None:
            self._reader.join(2.0)
        if self._scratch is not None:
            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def lines(self, contains: str) -> list[str]:
        """PX4 console lines (colour codes stripped) that contain ``contains``."""
        return [line for line in self.output if contains in line]

    def _read_output(self) -> None:
        proc = self._proc
        if proc is None or proc.stdout is None:
            return
        for raw in proc.stdout:
            line = _ANSI.sub("", raw.rstrip("\n"))
            self.output.append(line)
            log.debug("px4[%d] %s", self.instance, line)
            self._note(line)

    def _note(self, line: str) -> None:
        """Follow the console: ready to arm, armed, and the first simulated sensor lost after arming."""
        if READY_LINE in line:
            self._ready.set()
        if ARMED_LINE in line:
            self._armed_once = True
        elif self._armed_once and SENSOR_LOST_LINE in line and self.sensor_lost_in_flight is None:
            self.sensor_lost_in_flight = line.strip()
