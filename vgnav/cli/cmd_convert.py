"""``vgnav convert LOG --out FLIGHT``: write a PX4 ``.ulg`` or ArduPilot ``.bin`` as a flight directory.

Also home of the log options shared with ``run`` and ``info`` (``--imu-instance``,
``--gnss-instance``; ``run`` also ``--gnss-delay``, ``--fix-sigma-scale``): this module's
:func:`register` adds them to those two commands' parsers, which ``vgnav.cli.main``
registers before it (``COMMANDS``), so the options live in one place. Parsing imports
nothing heavy; pyulog / pymavlink are imported when a log is read (docs/logs.md).
"""

from __future__ import annotations

import argparse
import sys

from vgnav.cli.options import integer, number, output_dir

#: ``--imu-instance`` / ``--gnss-instance`` bounds (vgnav.loaders.base.INSTANCE_MAX).
INSTANCE_MAX = 15
#: ``--gnss-delay`` [s] and ``--fix-sigma-scale`` bounds (vgnav.loaders.base).
GNSS_DELAY_MAX_S = 10.0
FIX_SIGMA_SCALE_MAX = 1e3


def add_log_options(p: argparse.ArgumentParser, *, fixes: bool = True) -> None:
    """The options that pick what a flight log becomes (ignored by nothing: on a flight
    directory a non-default value is an error). ``fixes``: also ``--gnss-delay`` and
    ``--fix-sigma-scale``."""
    g = p.add_argument_group("flight logs (.ulg, .bin)")
    g.add_argument("--imu-instance", type=integer(0, INSTANCE_MAX), default=0, metavar="N",
                   help=f"which IMU of the log, N in [0, {INSTANCE_MAX}] (PX4: sensor_combined's instance; "
                        "ArduPilot: IMU, IMU2, ... ; default: 0)")
    g.add_argument("--gnss-instance", type=integer(0, INSTANCE_MAX), default=0, metavar="N",
                   help=f"which GNSS receiver of the log, N in [0, {INSTANCE_MAX}] (PX4: vehicle_gps_position's "
                        "instance; ArduPilot: GPS, GPS2; default: 0)")
    if fixes:
        g.add_argument("--gnss-delay", type=number(0.0, GNSS_DELAY_MAX_S, unit="s"), default=None, metavar="S",
                       help=f"GNSS latency in seconds, in [0, {GNSS_DELAY_MAX_S:g}]: a fix logged at t was captured "
                            "at t - S and arrives at t (default: the log's EKF2_GPS_DELAY / GPS_DELAY_MS, else "
                            "PX4 0.11 s, ArduPilot 0.2 s)")
        g.add_argument("--fix-sigma-scale", type=number(0.0, FIX_SIGMA_SCALE_MAX, lo_open=True), default=1.0,
                       metavar="K", help=f"multiply the fix sigmas (PX4 eph/epv, ArduPilot GPA HAcc/VAcc) by K, "
                                         f"in (0, {FIX_SIGMA_SCALE_MAX:g}] (default: 1)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``convert`` subcommand, and the log options to ``run`` and ``info``."""
    p = subparsers.add_parser(
        "convert", help="write a PX4 .ulg or ArduPilot .bin log as a flight directory",
        description="Read a flight log (PX4 ULog .ulg via pyulog, ArduPilot DataFlash .bin via pymavlink: "
                    "pip install 'vgnav[logs]') and write it as a flight directory: IMU, GNSS fixes (fix0, "
                    "with their delay and sigmas), barometer, magnetometer and GNSS velocity (gnssvel0), "
                    "world ENU about the first valid GNSS fix, body FLU, stamps in ns since boot; plus "
                    "FLIGHT/autopilot.tum (the autopilot's own estimate) and FLIGHT/gnss_track.tum (the GNSS "
                    "fixes, a position reference). 'vgnav run LOG' and 'vgnav run FLIGHT' give the same "
                    "outputs. Written atomically. See docs/logs.md.")
    p.add_argument("log", metavar="LOG", help="PX4 .ulg or ArduPilot .bin file (with --fixes-from-truth: a flight directory)")
    p.add_argument("--out", required=True, type=output_dir, metavar="FLIGHT",
                   help="output flight directory (must not exist or be empty, unless --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace FLIGHT if it already holds a flight")
    p.add_argument("--name", default=None, help="flight name in flight.yaml (default: the log's file name)")
    add_log_options(p)
    t = p.add_argument_group("fixes from ground truth (LOG is then a flight directory, e.g. a EuRoC sequence)")
    t.add_argument("--fixes-from-truth", action="store_true",
                   help="write LOG (a flight directory) to FLIGHT with fix0 = its ground truth sampled at --fix-rate "
                        "plus Gaussian noise of --fix-sigma per axis (no delay); the truth also becomes the flight's "
                        "ground truth when it has none. For flights without GNSS (EuRoC). docs/logs.md")
    t.add_argument("--truth", default=None, metavar="FILE",
                   help="the truth to use (TUM or EuRoC CSV; default: the flight's ground truth, else the only *.tum "
                        "file next to mav0/)")
    t.add_argument("--fix-rate", type=number(0.0, 100.0, lo_open=True, unit="Hz"), default=1.0, metavar="HZ",
                   help="rate of the truth fixes, in (0, 100] Hz (default: 1)")
    t.add_argument("--fix-sigma", type=number(0.0, 1000.0, lo_open=True, unit="m"), default=0.5, metavar="M",
                   help="noise standard deviation per axis [m], also the fixes' sigma, in (0, 1000] (default: 0.5)")
    t.add_argument("--seed", type=integer(0, 2 ** 32 - 1), default=0, metavar="N",
                   help="random seed of the noise (default: 0; the same seed writes the same fixes)")
    p.set_defaults(func=run)
    # run and info take logs too; their parsers are registered before this one.
    for name, fixes in (("run", True), ("info", False)):
        sp = subparsers.choices.get(name)
        if sp is not None and not any("--imu-instance" in a.option_strings for a in sp._actions):
            add_log_options(sp, fixes=fixes)


def run(args: argparse.Namespace) -> int:
    """Execute ``vgnav convert``."""
    if args.fixes_from_truth:
        return _run_truth_fixes(args)
    from vgnav.loaders import options_from_args
    from vgnav.loaders.convert import AUTOPILOT_TUM, GNSS_TRACK_TUM, convert_log
    from vgnav.sensors import plugin

    loaded = convert_log(args.log, args.out, options_from_args(args), overwrite=args.overwrite, name=args.name,
                         emit_warnings=False)
    f = loaded.flight
    parts = [f"imu0 {len(f.imu.stamps_ns)}", f"fix0 {len(f.fix.stamps_ns) if f.fix is not None else 0}"]
    parts += [f"{plugin(k).folder} {len(v.stamps_ns)}" for k, v in f.sensors.items()]
    tracks = [n for n, t in ((AUTOPILOT_TUM, loaded.autopilot), (GNSS_TRACK_TUM, loaded.gnss_track))
              if t is not None and len(t)]
    print(f"wrote {args.out}: {', '.join(parts)} samples" + (f"; {', '.join(tracks)}" if tracks else ""),
          file=sys.stderr)
    for w in loaded.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _run_truth_fixes(args: argparse.Namespace) -> int:
    """``vgnav convert FLIGHT --out F --fixes-from-truth``."""
    from vgnav.errors import VgnavError
    from vgnav.loaders import options_from_args
    from vgnav.loaders.truth_fixes import TruthFixOptions, convert_with_truth_fixes

    bad = options_from_args(args).log_specific
    if bad:
        raise VgnavError(f"{', '.join(bad)}: flight-log options; --fixes-from-truth reads a flight directory")
    f = convert_with_truth_fixes(args.log, args.out, TruthFixOptions(args.fix_rate, args.fix_sigma, args.seed),
                                 truth=args.truth, overwrite=args.overwrite, name=args.name)
    rec = f.extra["fixes_from_truth"]
    print(f"wrote {args.out}: imu0 {len(f.imu.stamps_ns)}, fix0 {rec['count']} fixes from {rec['truth']} at "
          f"{rec['rate_hz']:g} Hz, sigma {rec['sigma_m']:g} m, seed {rec['seed']}", file=sys.stderr)
    return 0
