"""PoseHistory: poses by stamp, robust to lockstep re-sends, reset by a looped replay."""

import numpy as np

from services.io.frames import PoseHistory

S = 1_000_000_000


def _pose(x: float) -> np.ndarray:
    p = np.eye(4)
    p[0, 3] = x
    return p


def test_re_sent_poses_go_in_stamp_order_and_a_loop_starts_over():
    h = PoseHistory()
    for t in (0, 1, 2, 3):
        h.add(t * S, _pose(t))
    h.add(2 * S, _pose(2))  # re-sent with its frame after a restart: same stamp, replaced, not appended
    assert h.stamps == [0, S, 2 * S, 3 * S]
    h.add(int(1.5 * S), _pose(1.5))  # an older one within the horizon: inserted in order
    assert h.at(int(1.7 * S))[0, 3] == 1.5 and h.at(3 * S + 1)[0, 3] == 3
    h.add(3 * S - PoseHistory.RESEND_HORIZON_NS - 1 + 20 * S, _pose(20))  # forward: appended
    h.add(0, _pose(0))  # 20 s back: a looped replay, a new history
    assert h.stamps == [0] and h.at(5 * S)[0, 3] == 0
    assert PoseHistory().at(0) is None
