"""Trajectory evaluation: association, alignment and error metrics.

Typical use::

    from vgnav.metrics import Alignment, evaluate, load_trajectory
    report = evaluate(load_trajectory("est.tum"), load_trajectory("flight/"),
                      align=Alignment.SE3)
    print(report.to_dict())

See docs/evaluation.md for every metric's definition.
"""

from vgnav.metrics.align import Alignment, AlignmentResult, fit_alignment, umeyama
from vgnav.metrics.associate import Association, associate
from vgnav.metrics.evaluate import EvalReport, evaluate, format_report
from vgnav.metrics.load import load_trajectory

__all__ = [
    "Alignment", "AlignmentResult", "Association", "EvalReport", "associate",
    "evaluate", "fit_alignment", "format_report", "load_trajectory", "umeyama",
]
