"""Pure fault detectors for the estimator driver (numpy / scipy only, no gtsam).

Each detector takes plain arrays or measurement objects on the estimator clock
(float seconds) and returns cleaned data and / or a
:class:`~vgnav.estimation.health.FaultEvent` whose ``fault_<kind>`` flag the
health track puts on the states it spans. The rules, their thresholds, where the
thresholds come from and what breaks them are in docs/faults.md; each function's
docstring repeats its own.

Detectors (repro case of shared/repro/faults-2026-12-20.sh, causal or batch, event kind):

* :func:`drop_duplicate_fixes` - B2, one fix written 10 times; batch; ``duplicate_fix``.
* :func:`find_frozen_fixes` - a receiver repeating itself; batch; ``fix_frozen`` (report only).
* :func:`split_fixes_outside` - B9d, fixes before the first IMU sample; batch; ``fix_outside_imu``.
* :func:`estimate_time_offset`, :func:`scan_time_offset` - B8, fix stamps 2 s late; batch;
  ``time_offset`` (:func:`time_offset_event`).
* :class:`BaroStepDetector` - B7, a +50 m barometer step; causal; ``baro``.
* :func:`find_baro_steps` - B7; batch; ``baro``.
* :class:`ResetMonitor` - chi-square gate with a timeout reset; causal; ``fix_rejected``.
"""

from vgnav.estimation.faults.baro_steps import BaroStepConfig, BaroStepDetector, StepEvent, find_baro_steps
from vgnav.estimation.faults.fixes import (DUPLICATE_RTOL, DUPLICATE_TIME_TOL_S, drop_duplicate_fixes,
                                           find_frozen_fixes, split_fixes_outside)
from vgnav.estimation.faults.gate import Decision, ResetMonitor
from vgnav.estimation.faults.time_offset import (TimeOffsetEstimate, estimate_time_offset, scan_time_offset,
                                                 time_offset_event)

__all__ = [
    "DUPLICATE_RTOL", "DUPLICATE_TIME_TOL_S",
    "drop_duplicate_fixes", "find_frozen_fixes", "split_fixes_outside",
    "TimeOffsetEstimate", "estimate_time_offset", "scan_time_offset", "time_offset_event",
    "BaroStepConfig", "StepEvent", "BaroStepDetector", "find_baro_steps",
    "Decision", "ResetMonitor",
]

