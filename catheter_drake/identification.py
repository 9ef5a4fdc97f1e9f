"""Identification of the catheter's segment stiffness from measured tip deflections.

The contact forces the FEM controller estimates are as good as the FE model's stiffness
(BENCHMARKS.md, Table I: a 20 % stiffer bending section gives estimates ~20 % low). The
calibration here is the laboratory procedure a robot with one tip tracker allows: the
catheter protrudes by known lengths from a rigid introducer sheath
(``models/environments/calibration_sheath.yaml``), its cables slack, and a known tip load
(a weight on a thread over a pulley) deflects the protruding part; the tracker measures
the tip with and without the load. Short protrusions bend the soft bending section only,
long ones the shaft as well, so the deflections separate the two segments' Young's moduli.

The unknowns are scale factors of the nominal moduli, one per segment named; they are
fitted by nonlinear least squares (``scipy.optimize.least_squares``, on their logarithms
so they stay positive) with the FE model solved to equilibrium for every case. Units: m,
N; deflection = loaded tip - unloaded tip, world frame (the tracker's registration
offset cancels in the difference).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .fem.catheter import CatheterSpec
from .fem.model import FEModel, Inputs
from .scenario import MismatchSpec
from .yamlio import Where, check, load_dataclass

__all__ = ["LoadCase", "StiffnessFit", "MeasuredDeflection", "CalibrationData", "load_calibration_data",
           "scaled_catheter", "tip_deflections", "identify_stiffness"]


@dataclass(frozen=True)
class LoadCase:
    """One calibration measurement: the catheter at ``insertion`` (m), cables slack, a tip
    force ``force`` (3, N, world)."""

    insertion: float
    force: tuple[float, float, float]


@dataclass
class StiffnessFit:
    """Result of :func:`identify_stiffness`.

    scales: segment name -> identified factor on the nominal Young's modulus;
    std: segment name -> its standard deviation (from the residual and the Jacobian at
    the solution; None when the noise level cannot be estimated, e.g. a square problem);
    rms: RMS of the fitted deflection residuals (m); deflections: (n, 3) the model's at
    the solution (m); evaluations: FE model evaluations used; status: the optimiser's
    message."""

    scales: dict[str, float]
    std: dict[str, float] | None
    rms: float
    deflections: np.ndarray
    evaluations: int
    status: str


@dataclass
class MeasuredDeflection:
    """One measured pose of a calibration data file: insertion (m), tip force (3, N,
    world) and the tracker's deflection = mean loaded tip - mean unloaded tip (3, m, world)."""

    insertion: float
    force: tuple[float, float, float]
    deflection: tuple[float, float, float]

    def validate(self, where: Where) -> None:
        check(abs(self.insertion) <= 1.0, where.child("insertion"), self.insertion, "must be within 1 m")
        check(any(self.force), where.child("force"), list(self.force), "must be a non-zero force (N)")
        check(max(abs(v) for v in self.force) <= 10.0, where.child("force"), list(self.force),
              "must be at most 10 N per component")
        check(max(abs(v) for v in self.deflection) <= 0.2, where.child("deflection"), list(self.deflection),
              "must be within 0.2 m per component (metres, not mm)")


@dataclass
class CalibrationData:
    """A calibration data file (YAML): the measured poses (``cases``) and free text on how
    they were taken (``description``). SI units, world frame."""

    cases: list[MeasuredDeflection]
    description: str = ""

    def validate(self, where: Where) -> None:
        check(len(self.cases) >= 1, where.child("cases"), self.cases, "must list at least one measured pose")

    def load_cases(self) -> list[LoadCase]:
        return [LoadCase(c.insertion, tuple(c.force)) for c in self.cases]

    def deflections(self) -> np.ndarray:
        return np.array([c.deflection for c in self.cases], float)


def load_calibration_data(path) -> CalibrationData:
    """Load a calibration data file (raises ConfigError naming file, field and value)."""
    return load_dataclass(CalibrationData, path)


def scaled_catheter(spec: CatheterSpec, scales: dict[str, float]) -> CatheterSpec:
    """``spec`` with the Young's modulus of each named segment multiplied by its scale."""
    return MismatchSpec(stiffness_scale=dict(scales)).apply(spec)


def _check_cases(cases) -> list[LoadCase]:
    cases = list(cases)
    if not cases:
        raise ValueError("identification needs at least one LoadCase")
    for i, c in enumerate(cases):
        if not isinstance(c, LoadCase):
            raise ValueError(f"cases[{i}] must be a LoadCase, got {type(c).__name__}")
        f = np.asarray(c.force, float)
        if f.shape != (3,) or not np.isfinite(f).all() or not np.any(f):
            raise ValueError(f"cases[{i}].force must be a finite non-zero 3-vector (N), got {c.force}")
        if not math.isfinite(c.insertion):
            raise ValueError(f"cases[{i}].insertion must be finite (m), got {c.insertion}")
    return cases


def tip_deflections(spec: CatheterSpec, environment, cases) -> np.ndarray:
    """Tip deflection of the FE model of ``spec`` in ``environment`` under each case's load
    (n, 3, m): the equilibrium with the load minus the one without, cables slack.

    Raises:
        ValueError: bad cases; RuntimeError: an equilibrium did not converge (names the case).
    """
    cases = _check_cases(cases)
    model = FEModel.from_spec(spec, environment)
    slack = np.zeros(model.n_cables)
    out = np.empty((len(cases), 3))
    for i, c in enumerate(cases):
        ins = float(c.insertion)
        r0 = model.solve(model.rest_state(ins), Inputs(insertion=ins, cable_tensions=slack))
        r1 = model.solve(r0.state, Inputs(insertion=ins, cable_tensions=slack, tip_force=np.asarray(c.force, float)),
                         load_steps=2)
        for r, what in ((r0, "unloaded"), (r1, "loaded")):
            if not r.converged:
                raise RuntimeError(f"cases[{i}] (insertion {ins:g} m, force {c.force} N): the {what} "
                                   f"equilibrium did not converge ({r.status}, residual {r.residual:.2e})")
        out[i] = model.tip_position(r1.state) - model.tip_position(r0.state)
    return out


def identify_stiffness(spec: CatheterSpec, environment, cases, measured, segments=None,
                       x0=None, bounds=(0.2, 5.0), on_evaluation=None) -> StiffnessFit:
    """Scale factors of the named segments' Young's moduli that make the FE model's tip
    deflections match ``measured`` ((n, 3) m, one row per case) in the least-squares sense.

    Args:
        spec: nominal catheter (its moduli are what the scales multiply).
        environment: the calibration set-up (e.g. the introducer sheath), or None.
        cases: the :class:`LoadCase` of each measurement.
        measured: (n, 3) measured deflections (m).
        segments: names of the segments to identify (default: all); the others keep
            their nominal modulus.
        x0: initial scales (default 1 for every segment).
        bounds: (low, high) admissible range of every scale.
        on_evaluation: called with the number of FE evaluations so far after each (progress).
    """
    cases = _check_cases(cases)
    meas = np.asarray(measured, float)
    if meas.shape != (len(cases), 3) or not np.isfinite(meas).all():
        raise ValueError(f"measured must be finite with shape ({len(cases)}, 3) (m), got {meas.shape}")
    names = [s.name for s in spec.segments]
    segs = list(names if segments is None else segments)
    for k in segs:
        if k not in names:
            raise ValueError(f"segment {k!r} is not a segment of catheter {spec.name!r} (segments: {names})")
    if not segs:
        raise ValueError("segments must name at least one segment")
    lo, hi = (float(b) for b in bounds)
    if not (0 < lo < 1 < hi):
        raise ValueError(f"bounds must satisfy 0 < low < 1 < high, got {bounds}")
    z0 = np.zeros(len(segs)) if x0 is None else np.log(np.asarray(x0, float))
    if z0.shape != (len(segs),) or not np.isfinite(z0).all():
        raise ValueError(f"x0 must be {len(segs)} positive finite scales, got {x0}")
    n_eval = [0]
    cache: dict = {}

    def model_deflections(z):
        key = z.tobytes()
        if key not in cache:
            n_eval[0] += 1
            cache[key] = tip_deflections(scaled_catheter(spec, dict(zip(segs, np.exp(z)))), environment, cases)
            if on_evaluation is not None:
                on_evaluation(n_eval[0])
        return cache[key]

    def residual(z):
        return (model_deflections(z) - meas).ravel()

    sol = least_squares(residual, z0, bounds=(np.full(len(segs), math.log(lo)), np.full(len(segs), math.log(hi))),
                        diff_step=1e-4, x_scale=1.0, xtol=1e-10, ftol=1e-12, gtol=1e-12)
    scales = dict(zip(segs, (float(v) for v in np.exp(sol.x))))
    res = sol.fun
    m, n = res.size, len(segs)
    std = None
    if m > n:
        sigma2 = float(res @ res) / (m - n)
        try:
            cov_z = sigma2 * np.linalg.inv(sol.jac.T @ sol.jac)
            # d scale = scale dz (first order)
            std = {k: float(scales[k] * math.sqrt(max(cov_z[i, i], 0.0))) for i, k in enumerate(segs)}
        except np.linalg.LinAlgError:
            std = None
    return StiffnessFit(scales, std, float(math.sqrt(float(res @ res) / m)), model_deflections(sol.x),
                        n_eval[0], str(sol.message))
