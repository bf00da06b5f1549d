"""Choices and defaults the parsers show, mirrored from the library so that building the parser
imports no estimator, simulator or vision code (``vgnav --help`` and ``vgnav info`` stay cheap).

Each value here is a copy of a library constant; tests/test_cli_imports.py checks every
one against its source, so a change in the library that is not copied here fails a test.
"""

from __future__ import annotations

# vgnav.estimation.config.EstimatorMode / DelayPolicy, vgnav.pipelines.flight_vision.Baseline / VisionMode
ESTIMATOR_MODES = ("batch", "isam2", "fixed-lag", "filter")
BASELINES = ("val-ekf", "satloc-kf")
DELAY_POLICIES = ("capture", "shift-forward", "at-arrival")
VISION_MODES = ("auto", "landmarks", "satloc", "none")

# vgnav.estimation.config.EstimatorConfig / TimelineConfig defaults
DELAY_POLICY = "capture"
KEYFRAME_RATE_HZ = 5.0
FIXED_LAG_S = 5.0
FILTER_LAG_S = 0.8
IMU_NOISE_MODES = ("auto", "fixed")  # --imu-noise (vgnav.estimation.imu_noise.ImuNoiseMode)
IMU_NOISE = "auto"

# vgnav.metrics.align.Alignment, vgnav.metrics.stats.SUCCESS_THRESHOLD_M
ALIGNMENTS = ("none", "se3", "sim3", "affine", "affine-axis")
ALIGNMENT = "se3"
SUCCESS_THRESHOLD_M = 25.0

# vgnav.sim.scenarios.Scenario, vgnav.sim.sensors.FixParams defaults
SCENARIOS = ("landing", "survey", "figure8", "lawnmower", "hover-then-go", "slow-approach", "side-flight",
             "aggressive-turns")
FIX_RATE_HZ = 1.0
FIX_DELAY_S = 0.485
FIX_SIGMA_H_M = 3.0
FIX_SIGMA_V_M = 5.0
FIX_OUTLIER_RATE = 0.0
FIX_OUTLIER_MAGNITUDE_M = 50.0

# vgnav.experiments.afrc.AfrcConfig defaults
AFRC_SEED = 1
AFRC_CAMERA_RATE_HZ = 2.0
AFRC_RESOLUTION = (4096, 2160)
AFRC_GNSS_UNTIL_S = 25.0
AFRC_MODES = ("isam2", "filter")

# vgnav.experiments.satloc_survey.SatlocSurveyConfig defaults
SATLOC_SEEDS = (1,)
SATLOC_DURATION_S = 180.0
SATLOC_GNSS_UNTIL_S = 20.0
SATLOC_CAMERA_RATE_HZ = 10.0
SATLOC_RESOLUTION = (640, 480)
SATLOC_MODE = "fixed-lag"
SATLOC_WORKERS = 2
