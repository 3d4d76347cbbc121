"""The real-PX4 tier: PX4 SITL (``../shared/px4-sitl``, SIH quadrotor, v1.17) with a ground station connected.

Every test here flies real PX4, as users fly it: a pymavlink GCS (system 245,
component 190, HEARTBEAT at 1 Hz, what QGroundControl does) is on PX4's GCS
link for the whole flight, and PX4 forwards its traffic to the API link where
MAVSDK listens. Each test gets its own PX4 process with its own temporary
rootfs (PX4's defaults every time), on instances 4, 5, 6 and 8, which no mock test uses
at the same time (tests run one at a time; PX4 instances above 9 would share
the API port 14549). PX4 runs in lockstep at real time or slower (0.7x on this
2-core machine), so flights are kept short.

Where the build is absent the tests are skipped with a one-line reason.

A test that fails after PX4 itself reported one of its simulated sensors dead in flight ("Preflight
Fail: No valid data from Baro 0" after arming, then "Failsafe: blind land"; seen once in CI, not
reproduced here, most likely SIH's lockstep on a starved host: PX4's later sih.cpp waits for the
controllers "under CPU load") flies once more on a fresh PX4, listed as RERUN in the summary: such a
flight says nothing about our code, which cannot stop PX4's baro. Any other failure fails at once.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import pytest

from sitl.ground_station import GroundStation
from sitl.px4_sitl import Px4Sitl, default_build_dir

_instances = itertools.cycle((4, 5, 6, 8))  # 7 and 9 are mock instances of other tests
# What the last failed test's PX4 said when it lost a sensor in flight, set at the fixture's teardown
# (tests run one at a time) and read by the rerun condition, which runs after the teardown.
_sensor_lost_in_last_test: list[str] = []


def _px4_faulted() -> bool:
    """The rerun condition: a PX4 of the failed test lost a simulated sensor in flight."""
    return bool(_sensor_lost_in_last_test)


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    """Keep each phase's report on the test, so the fixture knows at teardown whether the test failed."""
    report = yield
    setattr(item, f"report_{report.when}", report)
    if report.when == "setup":
        _sensor_lost_in_last_test.clear()  # a verdict is about its own test only
    return report


def real_time_factor(station: GroundStation) -> float | None:
    """PX4's boot clock against our wall clock over what the ground station heard (lockstep: <= 1).

    PX4's GCS link streams no SYSTEM_TIME; SCALED_PRESSURE (1 Hz there) carries the boot clock too."""
    times = station.messages("SYSTEM_TIME") or station.messages("SCALED_PRESSURE")
    if len(times) < 2 or times[-1].monotonic_s - times[0].monotonic_s < 2.0:
        return None
    boot_s = (float(times[-1].fields["time_boot_ms"]) - float(times[0].fields["time_boot_ms"])) / 1000.0
    return boot_s / (times[-1].monotonic_s - times[0].monotonic_s)


def _explain_failure(px4: Px4Sitl, station: GroundStation | None) -> None:
    """What CI needs to tell a slow or failsafing PX4 from a bug of ours (printed with the failure)."""
    print(f"--- PX4 SITL instance {px4.instance}: what it said before the failure ---")
    if station is not None:
        rtf = real_time_factor(station)
        print(f"real-time factor: {rtf:.2f}" if rtf is not None else "real-time factor: unknown")
        print(f"mode (GCS view): {station.snapshot().mode}")
        print("STATUSTEXT:", station.status_texts()[-25:])
    print("console:", *list(px4.output)[-30:], sep="\n  ")


def pytest_collection_modifyitems(config, items) -> None:
    here = __file__.rsplit("/", 1)[0]
    for item in items:
        if str(item.fspath).startswith(here):
            item.add_marker(pytest.mark.px4)
            item.add_marker(pytest.mark.flaky(reruns=1, condition=_px4_faulted))


@pytest.fixture(scope="session")
def px4_build():
    build = default_build_dir()
    if build is None:
        pytest.skip("real PX4 SITL not found (../shared/px4-sitl or $BUDDYDRONE_PX4_SITL): real-PX4 tier skipped")
    return build


@pytest.fixture
def px4_factory(px4_build, request) -> Iterator:
    """``px4, gcs = px4_factory(home=None)``: a ready PX4 with a GCS connected; both stopped afterwards."""
    started: list[tuple[Px4Sitl, GroundStation]] = []

    def make(home: tuple[float, float, float] | None = None, gcs: bool = True) -> tuple[Px4Sitl, GroundStation | None]:
        px4 = Px4Sitl(next(_instances), home=home, build_dir=px4_build).start()
        station = GroundStation(px4.ports.gcs_local_port, px4.ports.system_id).start() if gcs else None
        started.append((px4, station))
        if station is not None:
            assert station.wait_heard("HEARTBEAT", 5.0), "PX4 did not answer the ground station"
        return px4, station

    yield make
    call = getattr(request.node, "report_call", None)
    failed = call is None or call.failed
    for px4, station in started:
        if failed:
            _explain_failure(px4, station)
            lost = px4.sensor_lost_in_flight
            if lost is not None:
                _sensor_lost_in_last_test.append(lost)
                print(f"PX4 instance {px4.instance} lost a simulated sensor in flight ({lost!r}): "
                      "not a verdict on our code; the test flies once more on a fresh PX4")
        if station is not None:
            station.close()
        px4.stop()


@pytest.fixture
def px4(px4_factory):
    """A ready PX4 SITL with a ground station connected: ``(px4, gcs)``."""
    return px4_factory()
