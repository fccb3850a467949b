"""The simulation's closed-form foot kinematics is models3d's matrix chain."""

import numpy as np
import pytest

from models3d import elma_body
from sim_bridge.sim.feet import FootKinematics


@pytest.mark.parametrize("leg", elma_body.LEGS)
def test_closed_form_feet_match_the_matrix_chain(leg):
    foot = FootKinematics(leg)
    for alpha in np.linspace(-35, 35, 8):
        for beta in np.linspace(-40, 40, 8):
            assert np.allclose(
                foot(alpha, beta), elma_body.foot_position(leg, alpha, beta), atol=1e-12
            )
