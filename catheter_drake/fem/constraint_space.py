"""The FE model projected into constraint space (paper eqs. 5-8).

One linearisation of the FE model at configuration x gives, for the stacked constraint
rows ``[effector (n_e) | actuators (n_a) | contacts (n_c)]``::

    delta = W @ lam_ac + delta_free        (rows e, a, c; lam_ac = [lam_a, lam_c])

with ``W = H K^-1 H^T`` (restricted to the columns of the actuators and contacts, since the
effector carries no force) and ``delta_free = delta(x) + H dx_free``. Units: effector rows
in m (world frame), actuator rows in m (cable displacement, pulling positive), contact
rows in m (gap, positive = separated); forces lam in N. W in m/N.

This module holds the data only; :mod:`catheter_drake.fem.model` fills it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ConstraintSpace"]


@dataclass
class ConstraintSpace:
    """Compliance and free values over effector, actuator and contact rows.

    Attributes:
        W: (m, n_a + n_c) compliance, m = n_e + n_a + n_c; column j is the response of all
            rows to a unit force on actuator/contact j. W[n_e:, :] is symmetric PSD.
        delta_free: (m,) the rows' values after the free motion (lam = 0).
        n_e, n_a, n_c: number of effector, actuator and contact rows.
        contact_points: (n_c, 3) world points on the catheter where contacts act (m).
        contact_normals: (n_c, 3) unit direction of each contact force on the catheter.
        contact_surface_points: (n_c, 3) the matching points on the environment.
        contact_sources: (n_c,) int, 0 = tube, 1+i = obstacle i.
        n_t: tangential rows after the contacts (2 per frictional contact: the tangential
            displacement of its material point since the step's start, m, along its two
            tangents), 0 without friction; W then has n_a + n_c + n_t columns.
        friction_contacts: (n_t / 2,) the contact of each pair of tangential rows.
        contact_tangents: (n_t / 2, 2, 3) their unit tangents (world).
    """

    W: np.ndarray
    delta_free: np.ndarray
    n_e: int
    n_a: int
    n_c: int
    contact_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_surface_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_sources: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    n_t: int = 0
    friction_contacts: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    contact_tangents: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))

    @property
    def e(self) -> slice:
        return slice(0, self.n_e)

    @property
    def a(self) -> slice:
        return slice(self.n_e, self.n_e + self.n_a)

    @property
    def c(self) -> slice:
        return slice(self.n_e + self.n_a, self.n_e + self.n_a + self.n_c)

    @property
    def t(self) -> slice:
        return slice(self.n_e + self.n_a + self.n_c, self.n_e + self.n_a + self.n_c + self.n_t)

    # Blocks named as in the paper: W_xy = rows x, columns y.
    @property
    def W_ea(self) -> np.ndarray:
        return self.W[self.e, : self.n_a]

    @property
    def W_ec(self) -> np.ndarray:
        return self.W[self.e, self.n_a:self.n_a + self.n_c]

    @property
    def W_aa(self) -> np.ndarray:
        return self.W[self.a, : self.n_a]

    @property
    def W_ac(self) -> np.ndarray:
        return self.W[self.a, self.n_a:self.n_a + self.n_c]

    @property
    def W_ca(self) -> np.ndarray:
        return self.W[self.c, : self.n_a]

    @property
    def W_cc(self) -> np.ndarray:
        return self.W[self.c, self.n_a:self.n_a + self.n_c]

    @property
    def delta_e_free(self) -> np.ndarray:
        return self.delta_free[self.e]

    @property
    def delta_a_free(self) -> np.ndarray:
        return self.delta_free[self.a]

    @property
    def delta_c_free(self) -> np.ndarray:
        return self.delta_free[self.c]

    def predict(self, lam_ac: np.ndarray) -> np.ndarray:
        """All rows' values for forces ``lam_ac = [lam_a, lam_c]`` (linearised)."""
        return self.W @ lam_ac + self.delta_free

    def project_effector(self, P: np.ndarray, origin: np.ndarray | None = None) -> "ConstraintSpace":
        """Return a copy whose effector rows are ``P @ (delta_e - origin)``.

        ``P`` is (k, n_e), e.g. the 2 x 3 matrix [P_y; P_z]^T of the projection
        (Algorithm 1), which maps the 3D effector rows to the bending plane.
        """
        P = np.atleast_2d(np.asarray(P, float))
        k, ne = P.shape[0], self.n_e
        W = np.empty((k + self.W.shape[0] - ne, self.W.shape[1]))
        np.matmul(P, self.W[:ne], out=W[:k])
        W[k:] = self.W[ne:]
        d = np.empty(k + self.delta_free.shape[0] - ne)
        de = self.delta_free[:ne] if origin is None else self.delta_free[:ne] - np.asarray(origin, float)
        np.matmul(P, de, out=d[:k])
        d[k:] = self.delta_free[ne:]
        return ConstraintSpace(W, d, P.shape[0], self.n_a, self.n_c, self.contact_points,
                               self.contact_normals, self.contact_surface_points, self.contact_sources,
                               self.n_t, self.friction_contacts, self.contact_tangents)
