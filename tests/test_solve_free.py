"""FEModel.solve's compiled path (no rows but the effector's): load steps and non-convergence.

Reference: the elastica of a clamped rod under a dead tip load, k = PL^2/EI (Mattiasson
1981, DESIGN.md section 9): tip u/L, w/L.
"""
import numpy as np
import pytest

from catheter_drake.fem.catheter import Sections
from catheter_drake.fem.model import FEModel, Inputs

L, EI = 1.0, 1.0
ELASTICA = {1: (0.056433, 0.30172), 2: (0.16064, 0.49346)}


def rod():
    return FEModel(Sections.uniform(L, 50, EA=1e8, GA=1e8, EI=EI, GJ=1 / 1.3))


@pytest.mark.parametrize("k, steps", [(1, 1), (1, 3), (2, 1), (2, 4)])
def test_load_steps_reach_the_elastica(k, steps):
    m = rod()
    r = m.solve(m.rest_state(), Inputs(tip_force=[0, 0, -k * EI / L ** 2]), tol=1e-8, load_steps=steps,
                max_rotation_step=1.0)
    assert r.converged and r.status == "ok"
    assert r.iterations >= steps + 1          # at least one Newton step per load step, one more to check
    tip = m.tip_position(r.state)
    u, w = (L - tip[0]) / L, -tip[2] / L
    assert abs(u - ELASTICA[k][0]) < 1e-4 and abs(w - ELASTICA[k][1]) < 1e-4
    floor = 4 * np.finfo(float).eps * L * 1e8 / (L / 50)   # solve's documented floor, 4 eps X max(EA / L0)
    assert r.residual <= max(1e-8 * k, floor)


def test_iteration_limit_is_flagged_with_the_residual():
    m = rod()
    s = m.rest_state()
    p0 = s.p.copy()
    r = m.solve(s, Inputs(tip_force=[0, 0, -1.0]), tol=1e-8, max_iterations=2, max_rotation_step=1.0)
    assert not r.converged and r.status.startswith("not converged")
    assert r.iterations == 2
    assert r.residual > 1e-8                   # evaluated at the returned state
    assert np.array_equal(s.p, p0)             # the caller's state is untouched
    assert not np.array_equal(r.state.p, p0)   # the returned state is the last iterate
