"""Catheter model files: segments (section and material), cables, effector.

A catheter is a chain of ``nodes`` nodes from the base (node 0, clamped to the insertion
stage) to the tip. Its ``segments`` follow each other from the base; each has its own
tube section and material, so a stiff shaft and a soft bending section coexist. Nodes are
shared out between segments in proportion to their lengths, so that every segment
boundary is a node. Cables run in the wall at a fixed offset in the cross-section frame
(local y, z axes; local x is the catheter axis) from ``first_node`` to ``last_node``, where
they are anchored (their termination). A cable's ``friction`` is its tendon-sheath
friction coefficient mu_c (dimensionless, default 0: frictionless), its ``friction_play``
the distance (m, default 0) its drive moves back before its guides slip back on a reversal
(the cable's stretch across the stick band; the FE time step's model, fem/model.py).

All lengths in m, moduli in Pa, density in kg/m^3, angles in rad, tensions in N. Lengths
have plausibility bounds (:data:`LENGTH_BOUNDS`) so that millimetres written where metres
are expected are caught with a message that says so.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..yamlio import Where, check, check_metres, from_dict, load_dataclass

__all__ = ["SegmentSpec", "CableSpec", "CatheterSpec", "Sections", "load_catheter", "catheter_from_dict",
           "LENGTH_BOUNDS"]

LENGTH_BOUNDS = {             # m: plausible range of each length of a catheter file
    "catheter": (0.005, 3.0),        # whole length, sum of the segments
    "segment": (0.0, 3.0),           # one segment (> 0)
    "diameter": (1e-4, 0.05),        # outer diameter: 0.1 mm to 50 mm
    "cable_offset": (0.0, 0.025),    # > 0, at most the largest outer radius
    "cable_travel": (-0.1, 0.1),     # cable displacement limits
    "friction_play": (0.0, 0.005),   # a cable's play on reversal (friction)
    "tip_offset": (-0.05, 0.05),
    "contact_margin": (0.0, 0.01),   # > 0
    "position": (-5.0, 5.0),         # each coordinate of base_position
}


@dataclass
class SegmentSpec:
    """One length of tube with a uniform section and material."""

    name: str
    length: float                     # m
    outer_diameter: float             # m
    youngs_modulus: float             # Pa
    inner_diameter: float = 0.0       # m (0 for a solid rod)
    poisson_ratio: float | None = None
    shear_modulus: float | None = None  # Pa; give this or poisson_ratio
    density: float = 0.0              # kg/m^3, only used with gravity
    shear_correction: float | None = None  # Timoshenko k; default: Cowper's hollow circle

    def validate(self, where: Where) -> None:
        check(self.length > 0, where.child("length"), self.length, "must be > 0 (a zero-length element is not allowed)")
        check_metres(self.length, where.child("length"), *LENGTH_BOUNDS["segment"], lo_open=True)
        check(self.outer_diameter > 0, where.child("outer_diameter"), self.outer_diameter, "must be > 0")
        check_metres(self.outer_diameter, where.child("outer_diameter"), *LENGTH_BOUNDS["diameter"])
        check(0 <= self.inner_diameter < self.outer_diameter, where.child("inner_diameter"),
              self.inner_diameter, f"must be >= 0 and < outer_diameter ({self.outer_diameter})")
        check(self.youngs_modulus > 0, where.child("youngs_modulus"), self.youngs_modulus, "must be > 0")
        check((self.poisson_ratio is None) != (self.shear_modulus is None), where.child("poisson_ratio"),
              self.poisson_ratio, "give exactly one of poisson_ratio and shear_modulus")
        if self.poisson_ratio is not None:
            check(-1 < self.poisson_ratio <= 0.5, where.child("poisson_ratio"), self.poisson_ratio,
                  "must be in (-1, 0.5]")
        if self.shear_modulus is not None:
            check(self.shear_modulus > 0, where.child("shear_modulus"), self.shear_modulus, "must be > 0")
        check(self.density >= 0, where.child("density"), self.density, "must be >= 0")
        if self.shear_correction is not None:
            check(0 < self.shear_correction <= 1, where.child("shear_correction"), self.shear_correction,
                  "must be in (0, 1]")

    @property
    def G(self) -> float:
        if self.shear_modulus is not None:
            return self.shear_modulus
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def nu(self) -> float:
        if self.poisson_ratio is not None:
            return self.poisson_ratio
        return self.youngs_modulus / (2.0 * self.shear_modulus) - 1.0

    def section(self) -> dict:
        """Area A (m^2), second moment I (m^4), polar J (m^4), shear factor k."""
        ro, ri = self.outer_diameter / 2, self.inner_diameter / 2
        A = math.pi * (ro ** 2 - ri ** 2)
        I = math.pi / 4 * (ro ** 4 - ri ** 4)
        k = self.shear_correction
        if k is None:  # Cowper (1966), hollow circular section
            m, nu = ri / ro, min(max(self.nu, 0.0), 0.5)
            q = (1 + m * m) ** 2
            k = 6 * (1 + nu) * q / ((7 + 6 * nu) * q + (20 + 12 * nu) * m * m)
        return {"A": A, "I": I, "J": 2 * I, "k": k}


@dataclass
class CableSpec:
    """A cable in the wall, pulled at the base, anchored at ``last_node``."""

    name: str
    offset_radius: float              # m from the axis
    angle: float                      # rad, from local y towards local z
    first_node: int = 0
    last_node: int = -1               # negative counts from the tip (-1 = tip node)
    max_tension: float = 5.0          # N
    min_displacement: float = -0.01   # m (negative = paid out)
    max_displacement: float = 0.01    # m (positive = pulled)
    friction: float = 0.0             # tendon-sheath friction coefficient mu_c (capstan, see fem/cables.py)
    friction_play: float = 0.0        # m the drive moves back before the guides slip back (a reversal)

    def validate(self, where: Where) -> None:
        check(0.0 <= self.friction <= 2.0, where.child("friction"), self.friction, "must be in [0, 2]")
        check_metres(self.friction_play, where.child("friction_play"), *LENGTH_BOUNDS["friction_play"])
        check(self.offset_radius > 0, where.child("offset_radius"), self.offset_radius, "must be > 0")
        check_metres(self.offset_radius, where.child("offset_radius"), *LENGTH_BOUNDS["cable_offset"], lo_open=True)
        check(self.max_tension > 0, where.child("max_tension"), self.max_tension, "must be > 0")
        for name in ("min_displacement", "max_displacement"):
            check_metres(getattr(self, name), where.child(name), *LENGTH_BOUNDS["cable_travel"])
        check(self.min_displacement < self.max_displacement, where.child("max_displacement"),
              self.max_displacement, f"must be > min_displacement ({self.min_displacement})")


@dataclass
class CatheterSpec:
    """A whole catheter model file."""

    name: str
    nodes: int
    segments: list[SegmentSpec]
    cables: list[CableSpec] = field(default_factory=list)
    description: str = ""
    tip_offset: float = 0.0           # m along the tip's axis, effector point beyond the last node
    gravity: list[float] | None = None  # m/s^2 in the world frame; None: no gravity
    contact_samples_per_element: int = 3
    contact_margin: float = 3e-4      # m: samples closer than this to the environment are candidates
    insertion_axis: list[float] = field(default_factory=lambda: [1.0, 0.0, 0.0])
    base_position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # at insertion 0, m

    def validate(self, where: Where) -> None:
        check(len(self.segments) >= 1, where.child("segments"), self.segments, "needs at least one segment")
        check(self.nodes >= len(self.segments) + 1, where.child("nodes"), self.nodes,
              f"must be >= number of segments + 1 ({len(self.segments) + 1}) so each segment has an element")
        check(self.nodes <= 20000, where.child("nodes"), self.nodes, "must be <= 20000")
        total = sum(s.length for s in self.segments)
        check_metres(total, where.child("segments"), *LENGTH_BOUNDS["catheter"],
                     what=f"the catheter's length (sum of the segment lengths, {total:g})")
        check(self.contact_margin > 0, where.child("contact_margin"), self.contact_margin, "must be > 0 (m)")
        check_metres(self.contact_margin, where.child("contact_margin"), *LENGTH_BOUNDS["contact_margin"],
                     lo_open=True)
        check_metres(self.tip_offset, where.child("tip_offset"), *LENGTH_BOUNDS["tip_offset"])
        check(self.contact_samples_per_element >= 1, where.child("contact_samples_per_element"),
              self.contact_samples_per_element, "must be >= 1")
        for name in ("insertion_axis", "base_position") + (("gravity",) if self.gravity is not None else ()):
            v = getattr(self, name)
            check(len(v) == 3, where.child(name), v, "must be a list of 3 numbers")
        check(np.linalg.norm(self.insertion_axis) > 0, where.child("insertion_axis"), self.insertion_axis,
              "must not be zero")
        for i, x in enumerate(self.base_position):
            check_metres(x, where.child("base_position").child(i), *LENGTH_BOUNDS["position"])
        names = [c.name for c in self.cables]
        for i, cable in enumerate(self.cables):
            w = where.child("cables").child(i)
            check(cable.name not in names[:i], w.child("name"), cable.name,
                  f"cable names must be unique (cables[{names.index(cable.name)}] has it already)")
            first, last = self._node(cable.first_node), self._node(cable.last_node)
            check(0 <= first < self.nodes, w.child("first_node"), cable.first_node,
                  f"must index a node (0..{self.nodes - 1}, or negative from the tip)")
            check(0 <= last < self.nodes, w.child("last_node"), cable.last_node,
                  f"must index a node (0..{self.nodes - 1}, or negative from the tip)")
            check(first < last, w.child("last_node"), cable.last_node, f"must come after first_node ({cable.first_node})")
            seg_of_node = self.segment_of_node()
            for s in sorted(set(seg_of_node[first:last + 1])):
                seg = self.segments[s]
                check(seg.inner_diameter / 2 < cable.offset_radius < seg.outer_diameter / 2,
                      w.child("offset_radius"), cable.offset_radius,
                      f"must lie inside the wall of segment '{seg.name}' "
                      f"({seg.inner_diameter / 2:g} m < r < {seg.outer_diameter / 2:g} m, i.e. "
                      f"{seg.inner_diameter * 500:g} to {seg.outer_diameter * 500:g} mm)")

    def _node(self, i: int) -> int:
        return i + self.nodes if i < 0 else i

    def elements_per_segment(self) -> list[int]:
        """Share ``nodes - 1`` elements among segments in proportion to length (>= 1 each)."""
        n_el = self.nodes - 1
        lengths = np.array([s.length for s in self.segments])
        raw = lengths / lengths.sum() * n_el
        counts = np.maximum(1, np.floor(raw).astype(int))
        while counts.sum() < n_el:
            counts[np.argmax(raw - counts)] += 1
        while counts.sum() > n_el:
            j = np.argmax(np.where(counts > 1, counts - raw, -np.inf))
            counts[j] -= 1
        return counts.tolist()

    def segment_of_element(self) -> np.ndarray:
        return np.repeat(np.arange(len(self.segments)), self.elements_per_segment())

    def segment_of_node(self) -> np.ndarray:
        """Segment index for each node (a boundary node belongs to the distal segment)."""
        seg = self.segment_of_element()
        return np.concatenate([seg, seg[-1:]])

    def cable_nodes(self, cable: CableSpec) -> tuple[int, int]:
        return self._node(cable.first_node), self._node(cable.last_node)


@dataclass
class Sections:
    """Per-element arrays derived from a CatheterSpec (SI units)."""

    L0: np.ndarray          # (ne,) rest lengths, m
    C_gamma: np.ndarray     # (ne, 3) EA, kGA_y, kGA_z (N) - shear already includes the
                            # residual-bending-flexibility correction, see beam.py
    C_kappa: np.ndarray     # (ne, 3) GJ, EI_y, EI_z (N m^2)
    radius: np.ndarray      # (ne,) outer radius, m (contact surface)
    mass: np.ndarray        # (ne,) kg

    @classmethod
    def from_spec(cls, spec: CatheterSpec) -> "Sections":
        counts = spec.elements_per_segment()
        L0, Cg, Ck, rad, mass = [], [], [], [], []
        for seg, n in zip(spec.segments, counts):
            s = seg.section()
            E, G = seg.youngs_modulus, seg.G
            le = seg.length / n
            L0 += [le] * n
            Cg += [[E * s["A"], s["k"] * G * s["A"], s["k"] * G * s["A"]]] * n
            Ck += [[G * s["J"], E * s["I"], E * s["I"]]] * n
            rad += [seg.outer_diameter / 2] * n
            mass += [seg.density * s["A"] * le] * n
        return cls(np.array(L0), np.array(Cg), np.array(Ck), np.array(rad), np.array(mass))

    @classmethod
    def uniform(cls, length: float, n_elements: int, EA: float, GA: float, EI: float, GJ: float,
                radius: float = 0.0, mass_per_length: float = 0.0) -> "Sections":
        """A uniform beam given directly by its stiffnesses (for tests and references)."""
        ne = n_elements
        le = length / ne
        return cls(np.full(ne, le), np.tile([EA, GA, GA], (ne, 1)), np.tile([GJ, EI, EI], (ne, 1)),
                   np.full(ne, radius), np.full(ne, mass_per_length * le))


def load_catheter(path: str | Path) -> CatheterSpec:
    """Load and validate a catheter YAML file (raises ConfigError naming file/field/value/rule)."""
    return load_dataclass(CatheterSpec, path)


def catheter_from_dict(data: dict, source: str = "<dict>") -> CatheterSpec:
    return from_dict(CatheterSpec, data, source)
