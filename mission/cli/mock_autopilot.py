"""``buddydrone sitl``: run the mock autopilot until Ctrl-C or SIGTERM."""

from __future__ import annotations

import argparse
import logging
import signal

from mission.cli import UserError


def _parse_home(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT (degrees, degrees, metres AMSL), got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"LAT,LON,ALT must be numbers, got {text!r}") from None
    return lat, lon, alt


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--instance", type=int, default=0, help="SITL instance N: ports 14540+N / 14580+N / 18570+N, system id N+1 (default 0)")
    parser.add_argument("--home", type=_parse_home, default=None, metavar="LAT,LON,ALT", help="home position (default PX4's 47.397742,8.545594,488)")
    parser.add_argument("--speedup", type=float, default=1.0, help="simulated time runs K times faster than the wall clock (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed for estimator noise, wind and packet loss")
    parser.add_argument("--no-noise", action="store_true", help="report the true position (no EKF-like wander)")
    parser.add_argument("--wind", type=str, default=None, metavar="N,E", help="mean wind towards north,east in m/s")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="set a PX4 parameter at boot (repeatable)")


def run(args: argparse.Namespace) -> int:
    from sitl.autopilot import PX4_DEFAULT_HOME, MockAutopilot, SitlConfig
    from sitl.px4_params import ParameterStore
    from sitl.vehicle_model import WindModel

    params: dict[str, float] = {}
    known = ParameterStore()
    for item in args.param:
        name, sep, value = item.partition("=")
        if not sep:
            raise UserError(f"--param expects NAME=VALUE, got {item!r}")
        if name not in known:
            raise UserError(f"--param: unknown PX4 parameter {name!r}")
        try:
            params[name] = float(value)
        except ValueError:
            raise UserError(f"--param {name}: value {value!r} is not a number") from None
    wind = WindModel()
    if args.wind:
        try:
            n, e = (float(v) for v in args.wind.split(","))
        except ValueError:
            raise UserError(f"--wind expects N,E in m/s, got {args.wind!r}") from None
        wind = WindModel(mean_ned_m_s=(n, e, 0.0), gust_std_m_s=0.3 * (n * n + e * e) ** 0.5)
    try:
        config = SitlConfig(
            instance=args.instance, home=args.home or PX4_DEFAULT_HOME, speedup=args.speedup, seed=args.seed,
            estimator_noise_m=0.0 if args.no_noise else 0.15, wind=wind, params=params,
        )
        autopilot = MockAutopilot(config)
        autopilot.open_links()
    except (ValueError, OSError) as exc:
        raise UserError(str(exc)) from None
    logging.getLogger("sitl").setLevel(min(logging.getLogger().level, logging.INFO) if args.verbose == 0 else logging.getLogger().level)
    if args.verbose == 0:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(asctime)s sitl: %(message)s"))
        logging.getLogger("sitl").addHandler(handler)
        logging.getLogger("sitl").propagate = False

    def _stop(signum: int, _frame: object) -> None:
        logging.getLogger("sitl").info("signal %d: stopping", signum)
        autopilot.request_stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    print(
        f"buddydrone sitl: PX4 mock instance {config.instance} (system id {config.system_id}) sending to "
        f"udp 127.0.0.1:{config.api_remote_port} (API) and :{config.gcs_remote_port} (GCS); Ctrl-C stops",
        flush=True,
    )
    autopilot.run_forever()
    print("buddydrone sitl: stopped", flush=True)
    return 0
