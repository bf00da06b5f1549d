"""Dead-reckon a flight's IMU from its first ground-truth state and compare with ground truth.

Checks a simulated flight's IMU against its ground truth:

    vgnav simulate survey --out /tmp/nf --noise-free
    python examples/integrate_imu.py /tmp/nf --seconds 60

Integration: GTSAM's preintegration (zero-order hold per sample) from the
first ground-truth NavState, with the ground-truth initial biases.
"""

from __future__ import annotations

import argparse
import sys

import gtsam
import numpy as np

from vgnav.errors import VgnavError
from vgnav.estimation.factors import ImuModelConfig, preintegration_params
from vgnav.flight import ns_to_s
from vgnav.io.flight_reader import read_flight


def dead_reckon_error(flight_dir: str, seconds: float) -> tuple[float, float]:
    """Position [m] and velocity [m/s] error after ``seconds`` of pure IMU integration."""
    fl = read_flight(flight_dir, check_images=False)
    if fl.groundtruth is None:
        raise VgnavError(f"{flight_dir}: no ground truth (mav0/state_groundtruth_estimate0)")
    gt, imu = fl.groundtruth, fl.imu
    t = ns_to_s(imu.stamps_ns, fl.t0_ns)
    tg = ns_to_s(gt.stamps_ns, fl.t0_ns)
    if t[-1] < seconds:
        raise VgnavError(f"{flight_dir}: flight is shorter than {seconds} s")
    pim = gtsam.PreintegratedCombinedMeasurements(
        preintegration_params(ImuModelConfig(noise=imu.noise)),
        gtsam.imuBias.ConstantBias(gt.b_a[0], gt.b_w[0]))
    k_end = int(np.searchsorted(t, seconds))
    for k in range(k_end):
        pim.integrateMeasurement(imu.accel[k], imu.gyro[k], t[k + 1] - t[k])
    w, x, y, z = gt.q_wxyz[0]
    start = gtsam.NavState(gtsam.Pose3(gtsam.Rot3(w, x, y, z), gt.p[0]), gt.v[0])
    pred = pim.predict(start, gtsam.imuBias.ConstantBias(gt.b_a[0], gt.b_w[0]))
    j = int(np.argmin(np.abs(tg - t[k_end])))
    return (float(np.linalg.norm(pred.pose().translation() - gt.p[j])),
            float(np.linalg.norm(pred.velocity() - gt.v[j])))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("flight", help="flight directory with ground truth")
    ap.add_argument("--seconds", type=float, default=60.0, help="integration time [s] (default 60)")
    args = ap.parse_args(argv)
    try:
        dp, dv = dead_reckon_error(args.flight, args.seconds)
    except VgnavError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"after {args.seconds:g} s of IMU integration: position error {dp:.4f} m, velocity error {dv:.5f} m/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
