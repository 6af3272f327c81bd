"""Dataset statistics: neighbour agreement on hand-made outcome patterns."""

import numpy as np

from tasks.reorientation.selfassess.stats import neighbour_agreement


def test_neighbour_agreement_known_patterns():
    # spots pass alternately (spot 0, 2, 4 pass): agreement inside a spot is 1, across spots 0
    passed = np.repeat(np.array([1, 0, 1, 0, 1], bool), 5)[None]
    pose = np.tile(np.array([0, 0, 1, 1, 2]), 5)[None]
    a = neighbour_agreement(passed, pose)
    assert a["adjacent_same_pose"] == 1.0 and a["adjacent_other_pose"] == 1.0
    assert a["adjacent_spot_same_combo"] == 0.0
    assert a["adjacent_same_pose_pairs"] == 10 and a["adjacent_other_pose_pairs"] == 10
    # only combo 0 of every spot passes: same-pose pairs (0,1) disagree, (2,3) agree
    passed = np.tile(np.array([1, 0, 0, 0, 0], bool), 5)[None]
    a = neighbour_agreement(passed, pose)
    assert a["adjacent_same_pose"] == 0.5 and a["adjacent_spot_same_combo"] == 1.0
    assert np.isclose(a["chance"], 0.2 ** 2 + 0.8 ** 2)
