"""``vgnav simulate SCENARIO --out DIR``: write a simulated flight directory with ground truth."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from vgnav.cli import defaults as D
from vgnav.cli.options import (CAMERA_RATE_HZ, SEED_MAX, SIM_DURATION_S, TIME_S, Range, check_number, number,
                               output_dir)
from vgnav.errors import VgnavError

if TYPE_CHECKING:
    from vgnav.flight import Flight, GeodeticOrigin
    from vgnav.sim import Scenario, SimConfig

FIX_RATE_HZ = Range(0.0, 200.0, lo_open=True, unit="Hz")  # at most the IMU rate
FIX_DELAY_S = Range(0.0, 60.0, unit="s")
FIX_SIGMA_M = Range(0.0, 1e4, lo_open=True, unit="m")
PROBABILITY = Range(0.0, 1.0)
SIM_CAMERA_RATE_HZ = Range(0.0, CAMERA_RATE_HZ.hi, unit="Hz")  # 0 = no camera


def _outage(text: str) -> tuple[float, float]:
    """Parse ``START:DURATION`` (seconds) for ``--fix-outage``."""
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        start, dur = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected START:DURATION in seconds (e.g. 60:30), got {text!r}") from None
    if not (math.isfinite(start) and math.isfinite(dur) and 0.0 <= start <= TIME_S.hi and 0.0 < dur <= TIME_S.hi):
        raise argparse.ArgumentTypeError(
            f"outage {text!r}: START must be in {TIME_S} and DURATION in (0, {TIME_S.hi:g}] seconds")
    return start, dur


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` subcommand."""
    p = subparsers.add_parser(
        "simulate", help="simulate a flight directory with ground truth",
        description="Simulate a flight and write it as a flight directory (EuRoC/ASL layout, "
                    "see docs/flight-format.md): 200 Hz IMU, 20 Hz barometer, delayed absolute "
                    "position fixes, ground truth (with the true IMU biases) at the IMU stamps, "
                    "and for 'landing' the AFRC helipad landmarks. Same seed => identical "
                    "files. Models and scenarios: docs/simulator.md.")
    p.add_argument("scenario", metavar="SCENARIO", choices=D.SCENARIOS,
                   help="'landing': 160 s approach on a 9 deg glideslope onto the AFRC helipad; "
                        "'survey': 6 min lawn-mower mapping flight at 100-300 m, 8-12 m/s; the robustness "
                        "families (docs/simulator.md): 'figure8', 'lawnmower', 'hover-then-go', "
                        "'slow-approach', 'side-flight', 'aggressive-turns'")
    p.add_argument("--out", required=True, type=output_dir, metavar="DIR",
                   help="output flight directory (must not exist or be empty, unless --overwrite)")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help=f"random seed, an integer in [0, {SEED_MAX}] (default: 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help=f"flight length in seconds, in {SIM_DURATION_S} (default: the scenario's, landing "
                        "160, survey 360; a shorter landing is cut short, a longer one rests on the pad)")
    p.add_argument("--fix-rate", type=float, default=D.FIX_RATE_HZ, metavar="HZ",
                   help=f"absolute fix capture rate in Hz, in {FIX_RATE_HZ} (default: {D.FIX_RATE_HZ:g})")
    p.add_argument("--fix-delay", type=number(FIX_DELAY_S.lo, FIX_DELAY_S.hi, unit="s"), default=D.FIX_DELAY_S,
                   metavar="S", help=f"fix latency, arrival = capture + delay, in seconds, in {FIX_DELAY_S} "
                                     f"(default: {D.FIX_DELAY_S:g})")
    p.add_argument("--fix-sigma", type=number(FIX_SIGMA_M.lo, FIX_SIGMA_M.hi, lo_open=True, unit="m"),
                   default=D.FIX_SIGMA_H_M, metavar="M",
                   help=f"horizontal (east/north) fix noise std in metres, in {FIX_SIGMA_M} "
                        f"(default: {D.FIX_SIGMA_H_M:g})")
    p.add_argument("--fix-sigma-up", type=number(FIX_SIGMA_M.lo, FIX_SIGMA_M.hi, lo_open=True, unit="m"),
                   default=D.FIX_SIGMA_V_M, metavar="M",
                   help=f"vertical fix noise std in metres, in {FIX_SIGMA_M} (default: {D.FIX_SIGMA_V_M:g})")
    p.add_argument("--fix-outlier-rate", type=float, default=D.FIX_OUTLIER_RATE, metavar="P",
                   help="probability in [0, 1] that a fix is an outlier displaced by "
                        f"{D.FIX_OUTLIER_MAGNITUDE_M:g} m in a random direction "
                        f"(default: {D.FIX_OUTLIER_RATE:g})")
    p.add_argument("--fix-outage", type=_outage, action="append", default=[],
                   metavar="START:DURATION",
                   help="no fixes captured in [START, START+DURATION) seconds from the start; "
                        "repeatable (e.g. --fix-outage 60:30)")
    p.add_argument("--noise-free", action="store_true",
                   help="perfect sensors: no IMU noise or biases, exact baro and fixes "
                        "(nominal sigma 0.01 m), no outliers; delays and outages still apply")
    p.add_argument("--camera-rate", type=number(0.0, CAMERA_RATE_HZ.hi, unit="Hz"), default=None, metavar="HZ",
                   help=f"camera frame rate in Hz, in {SIM_CAMERA_RATE_HZ}, 0 = no camera (default: landing 30 "
                        "(forward camera), survey 10 (downward camera)); frames are written as mav0/cam0 "
                        "(EuRoC layout)")
    p.add_argument("--resolution", default=None, metavar="WxH",
                   help="camera resolution in pixels (default: landing 1024x540 with the paper's "
                        "84 x 44.3 deg field of view, whose RED camera is 4096x2160; survey 640x480)")
    p.add_argument("--night", action="store_true",
                   help="landing only: night scene, dark ground, the landmarks are lights")
    p.add_argument("--no-camera", action="store_true", help="no camera (IMU, baro, fixes only)")
    p.add_argument("--map", default=None, metavar="PATH",
                   help="survey only: fly over this satellite map (a folder with tiles.csv) instead of the "
                        "procedural terrain; the world origin moves to the map's centre and FLIGHT/map gets a "
                        "different-looking rendition of it")
    p.add_argument("--name", default=None,
                   help="flight name written to flight.yaml (default: sim_<scenario>_seed<N>)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace DIR if it already holds a flight")
    p.set_defaults(func=run)


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """The :class:`SimConfig` the arguments describe (raises VgnavError on bad values, before any work)."""
    from vgnav.sim import FixParams, Scenario, SimConfig

    if not (isinstance(args.seed, int) and 0 <= args.seed <= SEED_MAX):
        raise VgnavError(f"--seed: seed must be an integer in [0, {SEED_MAX}], got {args.seed}")
    if args.duration is not None:
        check_number("--duration", "duration", args.duration, SIM_DURATION_S)
    check_number("--fix-rate", "fix rate", args.fix_rate, FIX_RATE_HZ)
    check_number("--fix-outlier-rate", "fix outlier rate", args.fix_outlier_rate, PROBABILITY)
    fix = replace(FixParams(), rate_hz=args.fix_rate, delay_s=args.fix_delay,
                  sigma_h=args.fix_sigma, sigma_v=args.fix_sigma_up,
                  outlier_rate=args.fix_outlier_rate, outages=tuple(args.fix_outage))
    return SimConfig(scenario=Scenario(args.scenario), seed=args.seed, duration=args.duration,
                     fix=fix, noise_free=args.noise_free, name=args.name)


def format_summary(flight: Flight, config: SimConfig, out: str) -> str:
    """A few lines describing the written flight."""
    from vgnav.flight import ns_to_s

    imu, baro, fix = flight.imu, flight.sensor("baro"), flight.fix
    lines = [
        f"simulated '{config.scenario.value}' -> {out}",
        f"  name {flight.name}, seed {config.seed}, "
        f"{'noise-free' if config.noise_free else 'noisy'}, "
        f"duration {ns_to_s(imu.stamps_ns[-1:], imu.stamps_ns[0])[0]:.2f} s, "
        f"t0 {int(imu.stamps_ns[0])} ns",
        f"  imu {imu.stamps_ns.size} samples @ {imu.rate_hz:g} Hz; groundtruth "
        f"{0 if flight.groundtruth is None else flight.groundtruth.stamps_ns.size} states",
    ]
    if baro is not None:
        lines.append(f"  baro {baro.stamps_ns.size} samples @ {baro.rate_hz:g} Hz")
    if fix is not None:
        outages = ", ".join(f"{s:g}+{d:g} s" for s, d in config.fix.outages) or "none"
        lines.append(f"  fix {fix.stamps_ns.size} fixes @ {config.fix.rate_hz:g} Hz, delay "
                     f"{config.fix.delay_s:g} s, outages {outages}")
    if flight.landmarks is not None:
        lines.append(f"  landmarks {len(flight.landmarks.names)}")
    if flight.cam0 is not None:
        c = flight.cam0
        lines.append(f"  cam0 {c.stamps_ns.size} frames @ {c.info.rate_hz:g} Hz, "
                     f"{c.info.resolution[0]}x{c.info.resolution[1]} px")
    if "map" in flight.extra:
        lines.append(f"  map {flight.extra['map'].get('path')} ({flight.extra['map'].get('format')})")
    return "\n".join(lines)


def camera_from_args(args: argparse.Namespace, scenario: Scenario, origin: GeodeticOrigin | None = None):
    """The camera generator the arguments ask for, or None (raises VgnavError on bad values)."""
    from vgnav.sim import Scenario
    from vgnav.sim.camera_sim import parse_resolution

    if args.map is not None and (scenario is not Scenario.SURVEY or args.no_camera):
        raise VgnavError("--map applies to the 'survey' scenario with its camera")
    if args.night and scenario is not Scenario.LANDING:
        raise VgnavError("--night applies to the 'landing' scenario only")
    if args.no_camera or (args.camera_rate is not None and args.camera_rate == 0):
        if args.night:
            raise VgnavError("--night needs the landing camera (drop --no-camera)")
        return None
    if scenario is Scenario.LANDING:
        from vgnav.sim.camera_sim import landing_camera

        res = parse_resolution(args.resolution or "1024x540")
        return landing_camera(rate_hz=30.0 if args.camera_rate is None else args.camera_rate, resolution=res,
                              night=args.night)
    from vgnav.geo import LocalFrame
    from vgnav.sim.survey_camera import survey_camera

    res = parse_resolution(args.resolution or "640x480")
    frame = None if origin is None else LocalFrame.from_origin(origin)
    return survey_camera(rate_hz=10.0 if args.camera_rate is None else args.camera_rate, resolution=res,
                         map_path=args.map, origin_frame=frame)


def map_centre_origin(map_dir: str, alt: float) -> GeodeticOrigin:
    """The centre of a tiles.csv map as the world origin (ellipsoidal height ``alt``)."""
    from vgnav.flight import GeodeticOrigin
    from vgnav.maps.tiles import read_tiles

    tiles = read_tiles(map_dir).tiles
    lat = [v for t in tiles for v in (t.top_left_lat, t.bottom_right_lat)]
    lon = [v for t in tiles for v in (t.top_left_lon, t.bottom_right_lon)]
    return GeodeticOrigin(lat=0.5 * (min(lat) + max(lat)), lon=0.5 * (min(lon) + max(lon)), alt=float(alt))


def check_target(out: str | Path, overwrite: bool) -> None:
    """Refuse, before simulating, an output that :func:`~vgnav.io.flight_writer.write_flight` would refuse."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise VgnavError(f"{out}: exists and is not a directory; cannot write a flight there")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise VgnavError(f"{out}: directory exists and is not empty; choose another output "
                             "or allow overwriting (--overwrite)")
        if not ((out / "mav0").is_dir() or (out / "flight.yaml").is_file()):
            raise VgnavError(f"{out}: refusing to overwrite a non-empty directory that is not a "
                             "flight (no mav0/ or flight.yaml in it)")


def run(args: argparse.Namespace) -> int:
    """Simulate and write the flight; prints a summary. Returns 0."""
    from vgnav.io.flight_writer import write_flight
    from vgnav.progress import Progress
    from vgnav.sim import default_sensors, simulate

    config = config_from_args(args)
    check_target(args.out, args.overwrite)
    if args.map is not None:
        from vgnav.sim.scenarios import SURVEY_ORIGIN

        config = replace(config, origin=map_centre_origin(args.map, SURVEY_ORIGIN.alt))
    camera = camera_from_args(args, config.scenario, config.origin)
    sensors = default_sensors() + (() if camera is None else (camera,))
    with Progress(1 + len(sensors), "vgnav simulate") as bar:
        last = [0]

        def advance(done: int, _total: int) -> None:
            bar.update(done - last[0])
            last[0] = done

        flight = simulate(config, sensors=sensors, progress=advance)
    writer = None if camera is None else camera.image_writer(flight)
    flight = camera.finish(flight) if camera is not None and hasattr(camera, "finish") else flight
    out = write_flight(flight, args.out, overwrite=args.overwrite, image_writer=writer)
    print(format_summary(flight, config, str(out)))
    return 0
