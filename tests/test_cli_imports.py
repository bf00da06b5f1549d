"""Building the parser imports nothing heavy; ``vgnav info`` neither; the parsers' mirrored defaults
(vgnav/cli/defaults.py) equal the library's. Import checks only: tests time nothing
(benchmarks/bench_cli_startup.py prints the CPU cost)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from vgnav.cli import defaults as D
from vgnav.cli.main import COMMANDS, build_parser, main

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("gtsam", "cv2", "rerun", "pycolmap", "matplotlib")


def _loaded_after(code: str, *args: str) -> list[str]:
    """The HEAVY modules in sys.modules after running ``code`` in a fresh interpreter (last stdout line)."""
    probe = textwrap.dedent(code) + textwrap.dedent(f"""
        import json, sys
        print(json.dumps(sorted(m for m in {HEAVY!r} + ("scipy",) if m in sys.modules)))
    """)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", probe, *args], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_building_the_parser_imports_nothing_heavy():
    loaded = _loaded_after("from vgnav.cli.main import build_parser\nbuild_parser()\n")
    assert [m for m in loaded if m in HEAVY] == []
    assert "scipy" not in loaded


def test_help_imports_nothing_heavy():
    loaded = _loaded_after("""
        from vgnav.cli.main import main
        try:
            main(["--help"])
        except SystemExit:
            pass
    """)
    assert [m for m in loaded if m in HEAVY] == []


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("flight") / "f20"
    assert main(["simulate", "survey", "--no-camera", "--duration", "20", "--out", str(d)]) == 0
    return d


def test_info_imports_no_estimator_or_vision_code(flight):
    loaded = _loaded_after("""
        import sys
        from vgnav.cli.main import main
        assert main(["info", sys.argv[1]]) == 0
    """, str(flight))
    for m in ("gtsam", "cv2", "rerun", "pycolmap", "matplotlib"):
        assert m not in loaded, m


def test_every_command_has_help(capsys):
    parser = build_parser()
    names = [c.replace("_", "-") for c in COMMANDS]
    for name in names:
        with pytest.raises(SystemExit) as info:
            parser.parse_args([name, "--help"])
        assert info.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: vgnav {name}")


def test_mirrored_defaults_equal_the_library():
    from vgnav.estimation.config import DelayPolicy, EstimatorConfig, EstimatorMode
    from vgnav.experiments.afrc import AfrcConfig
    from vgnav.experiments.satloc_survey import SatlocSurveyConfig
    from vgnav.metrics.align import Alignment
    from vgnav.metrics.stats import SUCCESS_THRESHOLD_M
    from vgnav.pipelines.flight_vision import Baseline, VisionMode
    from vgnav.sim import FixParams, Scenario

    assert D.ESTIMATOR_MODES == tuple(m.value for m in EstimatorMode)
    assert D.BASELINES == tuple(b.value for b in Baseline)
    assert D.DELAY_POLICIES == tuple(p.value for p in DelayPolicy)
    assert D.VISION_MODES == tuple(v.value for v in VisionMode)
    e = EstimatorConfig()
    assert (D.DELAY_POLICY, D.KEYFRAME_RATE_HZ, D.FIXED_LAG_S, D.FILTER_LAG_S) == (
        e.delay_policy.value, e.timeline.keyframe_rate_hz, e.fixed_lag, e.filter_lag)
    assert D.ALIGNMENTS == tuple(a.value for a in Alignment) and D.ALIGNMENT in D.ALIGNMENTS
    assert D.SUCCESS_THRESHOLD_M == SUCCESS_THRESHOLD_M
    assert D.SCENARIOS == tuple(s.value for s in Scenario)
    f = FixParams()
    assert (D.FIX_RATE_HZ, D.FIX_DELAY_S, D.FIX_SIGMA_H_M, D.FIX_SIGMA_V_M, D.FIX_OUTLIER_RATE,
            D.FIX_OUTLIER_MAGNITUDE_M) == (f.rate_hz, f.delay_s, f.sigma_h, f.sigma_v, f.outlier_rate,
                                           f.outlier_magnitude)
    a = AfrcConfig()
    assert (D.AFRC_SEED, D.AFRC_CAMERA_RATE_HZ, D.AFRC_RESOLUTION, D.AFRC_GNSS_UNTIL_S, D.AFRC_MODES) == (
        a.seed, a.camera_rate, tuple(a.resolution), a.gnss_until, tuple(m.value for m in a.modes))
    s = SatlocSurveyConfig()
    assert (D.SATLOC_SEEDS, D.SATLOC_DURATION_S, D.SATLOC_GNSS_UNTIL_S, D.SATLOC_CAMERA_RATE_HZ,
            D.SATLOC_RESOLUTION, D.SATLOC_MODE, D.SATLOC_WORKERS) == (
        tuple(s.seeds), s.duration, s.gnss_until, s.camera_rate, tuple(s.resolution), s.mode.value, s.workers)
