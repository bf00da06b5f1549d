"""The interface between image front-ends and the estimator's driver.

A front-end that needs the current estimate (to predict where landmarks fall,
to rotate a view north-up, to scale a homography by the altitude) implements
:class:`FrameFrontend`. The driver calls ``process(i, prediction)`` when frame
``i`` is captured, with the IMU prediction of the body state at that instant
from the estimate known *then* (causal: nothing later has been used), and
queues the returned measurements by their own arrival times, so a front-end
with latency (the satellite layer's ~485 ms) sets ``arrival = t + latency``
and the delay policy does the rest. The same protocol serves every back-end.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["FrameFrontend", "NavPrediction"]


@dataclass(frozen=True)
class NavPrediction:
    """The estimator's prediction of the body state at a frame's capture time.

    Attributes:
        t: capture time [s].
        world_T_body: (4, 4) body pose in the world (ENU, body FLU).
        v_world: (3,) velocity in the world frame [m/s].
        cov_p: (3, 3) world position covariance of the newest state before t
            [m^2] (None when the back-end did not compute it).
        previous: the previous frame's state re-predicted from the *same* estimate
            (for front-ends that compare consecutive frames: the relative motion then
            comes from the IMU, not from the updates in between); None if not asked
            for (``wants_previous``) or unavailable.
    """

    t: float
    world_T_body: np.ndarray
    v_world: np.ndarray
    cov_p: np.ndarray | None = None
    previous: NavPrediction | None = None


@runtime_checkable
class FrameFrontend(Protocol):
    """An image front-end in the estimator's loop.

    Attributes:
        frame_times: (N,) capture times of the frames [s], ascending.
        wants_covariance: ask the back-end for the position covariance at each
            frame (costs a marginal per frame in the smoothers).
        wants_previous: also re-predict the previous frame's state (optional
            attribute, default False).
    """

    frame_times: np.ndarray
    wants_covariance: bool

    def process(self, i: int, prediction: NavPrediction | None) -> Sequence:
        """Measurements from frame ``i`` (None prediction: estimator not initialised yet)."""
        ...
