"""Fixed-layout packing of an FE state and a contact set into a Drake discrete-state vector.

Layout: [FEModel.state_vector(state) (state + lam_a and per-contact-sample force hints,
the tangent estimates the FE model uses on its next linearisation) | contacts: count (1),
then max_contacts x (point 3, normal 3, magnitude 1, and with a frictional environment the
friction force 3)]; zeros in the hints mean "none yet".
Contacts beyond ``max_contacts`` are dropped from the output (largest kept) and counted.
"""
from __future__ import annotations

import numpy as np

from ..fem.model import BeamState
from .ports import ContactSet

__all__ = ["BeamCodec"]


class BeamCodec:
    def __init__(self, model, max_contacts: int):
        self.model = model
        self.n, self.a, self.cmax = int(model.n_nodes), int(model.n_cables), int(max_contacts)
        self.nb = 1 + 12 * self.n
        self.o_c = model.state_vector_size
        env = getattr(model, "environment", None)
        self.w = 10 if env is not None and env.frictional else 7  # columns per contact
        self.size = self.o_c + 1 + self.w * self.cmax

    def pack_state(self, v: np.ndarray, s: BeamState) -> None:
        v[:self.o_c] = self.model.state_vector(s)

    def state(self, v: np.ndarray) -> BeamState:
        return self.model.state_from_vector(v[:self.o_c])

    def positions(self, v: np.ndarray) -> np.ndarray:
        return np.asarray(v[1:1 + 3 * self.n]).reshape(self.n, 3)

    def frames(self, v: np.ndarray) -> np.ndarray:
        return np.asarray(v[1 + 3 * self.n:self.nb]).reshape(self.n, 3, 3)

    def pack_contacts(self, v: np.ndarray, points, normals, magnitudes, friction=None) -> int:
        """Store up to max_contacts contacts (largest normal force first), with their friction
        forces (c, 3) when the layout has them; returns how many were dropped."""
        m = np.asarray(magnitudes, float).ravel()
        block = v[self.o_c + 1:self.size]
        block.shape = (self.cmax, self.w)   # (a view written in place; raises where it would be a copy)
        if m.size > self.cmax:
            idx = np.argsort(-m)[:self.cmax]
            points, normals, m = np.asarray(points, float)[idx], np.asarray(normals, float)[idx], m[idx]
            friction = None if friction is None or not len(friction) else np.asarray(friction, float)[idx]
        k = m.size
        if k:
            block[:k, 0:3] = points
            block[:k, 3:6] = normals
            block[:k, 6] = m
            if self.w == 10:
                block[:k, 7:10] = friction if friction is not None and len(friction) else 0.0
        block[k:] = 0.0
        v[self.o_c] = k
        return int(np.size(magnitudes) - k)

    def contacts(self, v: np.ndarray) -> ContactSet:
        k = int(v[self.o_c])
        block = np.asarray(v[self.o_c + 1:self.size]).reshape(self.cmax, self.w)[:k]
        if self.w == 10:
            return ContactSet(block[:, 0:3].copy(), block[:, 3:6].copy(), block[:, 6].copy(), block[:, 7:10].copy())
        return ContactSet(block[:, 0:3].copy(), block[:, 3:6].copy(), block[:, 6].copy())
