"""Pure matching functions: shift hypotheses on repeated patterns, shift tolerance, pose support."""

import numpy as np

from vgnav.vision.landmark_matching import match_gated, shift_hypotheses, shift_tolerance, support


def _row_and_column(spacing=10.0):
    """A row and a column of equally spaced landmarks (cones along the TLOF side and the lead-in line)."""
    row = np.array([[100.0 + spacing * k, 200.0] for k in range(5)])
    col = np.array([[160.0, 230.0 + spacing * k] for k in range(5)])
    return np.vstack([row, col])


def test_plain_assignment_slides_along_a_repeated_pattern_but_a_hypothesis_is_the_true_shift():
    P = _row_and_column()
    true_shift = np.array([6.5, 6.5])            # more than half the 10 px spacing on both axes
    # The last cone of the row and of the column are not detected (merged, occluded, too faint).
    seen = np.ones(len(P), bool)
    seen[[4, 9]] = False
    D = P[seen] + true_shift
    # The optimal assignment then pairs landmarks with a neighbour's detection (shorter).
    i, j = match_gated(P, D, 12.0)
    assert i.size == seen.sum()
    wrong = np.sum(np.linalg.norm(D[j] - P[i] - true_shift, axis=1) > 0.5)
    assert wrong >= 6
    tol = shift_tolerance(P, cap_px=12.0)
    assert tol == 3.5                             # 0.35 of the 10 px spacing
    hyps = shift_hypotheses(P, D, 30.0, tol, k=4)
    assert hyps, "no hypothesis"
    shifts = np.array([h[0] for h in hyps])
    best = np.argmin(np.linalg.norm(shifts - true_shift, axis=1))
    np.testing.assert_allclose(shifts[best], true_shift, atol=1e-9)
    assert hyps[best][1] == seen.sum()            # supported by every detected landmark
    assert all(h[1] < seen.sum() for k, h in enumerate(hyps) if k != best)
    # Distinct hypotheses: no two within 2 * tol.
    d = np.linalg.norm(shifts[:, None] - shifts[None], axis=2)
    assert np.all(d[np.triu_indices(len(shifts), 1)] > 2 * tol)
    # Verification: the true shift's predictions are supported by every detection, a slid one not.
    assert support(P + true_shift, D, 1.0) == seen.sum()
    assert support(P + true_shift - [10.0, 0.0], D, 1.0) < seen.sum()


def test_shift_hypotheses_edge_cases():
    P = _row_and_column()
    assert shift_hypotheses(P, np.zeros((0, 2)), 30.0, 3.0, k=3) == []
    assert shift_hypotheses(np.zeros((0, 2)), P, 30.0, 3.0, k=3) == []
    assert shift_hypotheses(P, P, 30.0, 3.0, k=0) == []
    # Fewer than min_support landmarks agree: nothing.
    rng = np.random.default_rng(3)
    assert shift_hypotheses(P[:2], P[:2] + 4.0, 30.0, 1.0, k=3, min_support=3) == []
    D = rng.uniform(0, 400, (40, 2))
    for sh, n in shift_hypotheses(P, D, 30.0, 1.0, k=5):
        assert n >= 3
    assert shift_tolerance(P[:1], cap_px=5.0) == 5.0
    assert shift_tolerance(np.array([[0.0, 0.0], [0.5, 0.0]]), cap_px=5.0, floor_px=1.0) == 1.0
