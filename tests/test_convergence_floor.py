"""Equilibrium solves of a stiff rod converge at any mesh density.

The residual of a converged solve cannot fall below its round-off, which grows with the
element count (a node coordinate's rounding over an element length, times EA). A stiff
catheter-like rod (7 mm, 1.4 GPa) is solved with up to 2000 elements, with the default
tolerance and a tight one, and checked against the inextensible elastica for k = PL^2/EI
= 1 (DESIGN.md section 9, Mattiasson 1981).
"""
import numpy as np
import pytest

from catheter_drake.fem.catheter import Sections
from catheter_drake.fem.model import FEModel, Inputs

E, NU = 1.4e9, 0.3
D = 7e-3
L = 0.5
AREA = np.pi * D ** 2 / 4
I = np.pi * D ** 4 / 64
G = E / (2 * (1 + NU))
EA, EI, GJ = E * AREA, E * I, G * 2 * I
GA = G * AREA * 6 * (1 + NU) / (7 + 6 * NU)  # Timoshenko shear factor of a solid circle
ELASTICA_K1 = (0.056433, 0.30172, 0.46135)  # u/L, w/L, tip angle (rad)


@pytest.mark.parametrize("tol", [None, 1e-10], ids=["default-tol", "tol-1e-10"])
@pytest.mark.parametrize("ne", [25, 200, 400, 1600, 2000])
def test_stiff_rod_converges_at_any_mesh_density(ne, tol):
    m = FEModel(Sections.uniform(L, ne, EA, GA, EI, GJ))
    P = EI / L ** 2  # k = 1
    kw = {} if tol is None else {"tol": tol}
    r = m.solve(m.rest_state(), Inputs(tip_force=[0, 0, -P]), max_iterations=30, **kw)
    assert r.converged, f"{ne} elements: {r.status} after {r.iterations} iterations, residual {r.residual:.3g} N"
    tip = m.tip_position(r.state)
    t = r.state.R[-1][:, 0]
    u_ref, w_ref, a_ref = ELASTICA_K1
    # Extension (PL/EA ~ 1e-5 L) and shear (~4e-5 L) of this real section stay inside 1e-4 L.
    assert abs((L - tip[0]) - u_ref * L) < 1e-4 * L
    assert abs(-tip[2] - w_ref * L) < 1e-4 * L
    assert abs(np.arctan2(-t[2], t[0]) - a_ref) < 1e-4


def test_floor_follows_the_coordinate_size():
    """The same rod 2 m away from the origin (coarser coordinate grid) still converges."""
    ne = 400
    base = (1.2, -1.5, 0.4)
    m = FEModel(Sections.uniform(L, ne, EA, GA, EI, GJ), base_position=base)
    r = m.solve(m.rest_state(), Inputs(tip_force=[0, 0, -EI / L ** 2]), tol=1e-10, max_iterations=30)
    assert r.converged, f"{r.status}, residual {r.residual:.3g} N"
    tip = m.tip_position(r.state) - np.asarray(base)
    assert abs(-tip[2] - ELASTICA_K1[1] * L) < 1e-4 * L
