"""The built-in demo flight: a survey with delayed fixes and a fix outage."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from vgnav.errors import VgnavError

if TYPE_CHECKING:
    from vgnav.flight import Flight


@dataclass(frozen=True)
class DemoConfig:
    """The demo's flight.

    Attributes:
        seed: simulation seed.
        duration: flight length [s].
        outage: (start, duration) of the fix outage [s from the start].
        fix_rate: fix rate [Hz]. fix_sigma: fix noise (all axes) [m]. fix_delay: latency [s].
    """

    seed: int = 7
    duration: float = 240.0
    outage: tuple[float, float] = (120.0, 60.0)
    fix_rate: float = 2.0
    fix_sigma: float = 3.0
    fix_delay: float = 0.485


def demo_flight(cfg: DemoConfig = DemoConfig()) -> Flight:
    """Simulate the demo flight (survey scenario, see docs/simulator.md)."""
    from vgnav.sim import FixParams, Scenario, SimConfig, simulate  # here: DemoConfig stays cheap to import

    if not cfg.duration > 30:
        raise VgnavError(f"demo duration must exceed 30 s, got {cfg.duration}")
    fix = FixParams(rate_hz=cfg.fix_rate, delay_s=cfg.fix_delay, sigma_h=cfg.fix_sigma, sigma_v=cfg.fix_sigma,
                    outages=(cfg.outage,))
    return simulate(SimConfig(scenario=Scenario.SURVEY, seed=cfg.seed, duration=cfg.duration, fix=fix,
                              name=f"demo_survey_seed{cfg.seed}"))
