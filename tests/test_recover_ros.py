"""The ROS loop's recovery (``rwbike_bringup.recover_ros``): real nodes in lockstep.

Two runs of LQR with ideal sensing, one from a tilt it recovers from and one from beyond
the physical limit (3.10°), each judged from the plant's reports.
"""

from __future__ import annotations

import pytest

from rwbike_bringup.probe import Probe
from rwbike_bringup.recover_ros import lockstep_run

pytestmark = pytest.mark.system


@pytest.fixture
def probe():
    node = Probe('test_recover_probe')
    try:
        yield node
    finally:
        node.close()


@pytest.mark.parametrize('tilt_deg,recovered', [(3.0, True), (3.3, False)])
def test_a_lockstep_run_is_judged_from_the_plant_reports(probe, tmp_path, tilt_deg,
                                                         recovered):
    run = lockstep_run(probe, 'lqr', 'ideal', tilt_deg, 3.0, tmp_path / 'logs')
    assert run.clean, run
    assert run.recovered is recovered, run
    if recovered:
        assert run.ticks >= 300 and abs(run.final_tilt_deg) < 0.25
    else:  # stopped once fallen
        assert abs(run.final_tilt_deg) > 25.0 and run.notes
