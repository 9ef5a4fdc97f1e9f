"""Rigid registration of tracker coordinates to world (robot/model) coordinates.

``fit_rigid(tracker_points_m, world_points_m)`` finds the rotation R (det +1)
and translation t minimising sum |R p_tracker + t - p_world|^2, as the paper
does with seven keypoint pairs: the centroids give t once R is known, and R is
the Kabsch/Wahba solution on the centred points, computed by
``scipy.spatial.transform.Rotation.align_vectors`` (the SVD method of Arun, Huang
& Blostein 1987 / Umeyama 1991 without scale). It reports the RMS residual and
warns (``CalibrationWarning``) about pairs whose residual is an outlier.

Units: metres. Frames: ``p_world = R @ p_tracker + t``.
Files: JSON (``.json``) or YAML (``.yaml``/``.yml``) with keys ``rotation``
(3x3, row-major), ``translation_m`` (3), ``rms_residual_m``, ``n_pairs``.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from catheter_drake.files import write_text_atomic


class CalibrationWarning(UserWarning):
    """A point pair does not fit the rigid transform as well as the others."""


@dataclass(frozen=True)
class RigidCalibration:
    """``p_world = rotation @ p_tracker + translation_m`` (metres)."""

    rotation: np.ndarray
    translation_m: np.ndarray
    rms_residual_m: float = 0.0
    residuals_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    outliers: tuple = ()

    def __post_init__(self):
        R = np.asarray(self.rotation, float)
        t = np.asarray(self.translation_m, float)
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"rotation must be 3x3 and translation 3, got {R.shape} and {t.shape}")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.999:
            raise ValueError("rotation is not a proper rotation matrix (R R^T = I, det R = +1)")
        object.__setattr__(self, "rotation", R)
        object.__setattr__(self, "translation_m", t)

    @classmethod
    def identity(cls) -> "RigidCalibration":
        return cls(np.eye(3), np.zeros(3))

    def apply(self, p_tracker_m) -> np.ndarray:
        """World coordinates of tracker point(s) ``p_tracker_m`` ((3,) or (N, 3), metres)."""
        p = np.asarray(p_tracker_m, float)
        return p @ self.rotation.T + self.translation_m

    def to_dict(self) -> dict:
        return {"rotation": self.rotation.tolist(), "translation_m": self.translation_m.tolist(),
                "rms_residual_m": float(self.rms_residual_m), "n_pairs": int(len(self.residuals_m))}

    def save(self, path) -> None:
        path = Path(path)
        d = self.to_dict()
        if path.suffix in (".yaml", ".yml"):
            import yaml
            text = yaml.safe_dump(d, sort_keys=False)
        elif path.suffix == ".json":
            text = json.dumps(d, indent=2)
        else:
            raise ValueError(f"{path}: calibration files must end in .json, .yaml or .yml")
        write_text_atomic(path, text)

    @classmethod
    def load(cls, path) -> "RigidCalibration":
        path = Path(path)
        text = path.read_text()
        if path.suffix in (".yaml", ".yml"):
            import yaml
            d = yaml.safe_load(text)
        elif path.suffix == ".json":
            d = json.loads(text)
        else:
            raise ValueError(f"{path}: calibration files must end in .json, .yaml or .yml")
        if not isinstance(d, dict) or "rotation" not in d or "translation_m" not in d:
            raise ValueError(f"{path}: needs keys 'rotation' (3x3) and 'translation_m' (3)")
        unknown = set(d) - {"rotation", "translation_m", "rms_residual_m", "n_pairs"}
        if unknown:
            raise ValueError(f"{path}: unknown keys {sorted(unknown)}")
        try:
            return cls(np.array(d["rotation"], float), np.array(d["translation_m"], float),
                       float(d.get("rms_residual_m", 0.0)))
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None


def fit_rigid(tracker_points_m, world_points_m, outlier_factor: float = 3.0,
              outlier_floor_m: float = 0.5e-3) -> RigidCalibration:
    """SVD rigid fit of ``world ~ R tracker + t`` from N >= 3 non-collinear pairs ((N, 3) arrays, m).

    A pair is an outlier (CalibrationWarning) when its residual exceeds both
    ``outlier_factor`` times the median residual of the others and
    ``outlier_floor_m``.
    """
    A = np.asarray(tracker_points_m, float)
    B = np.asarray(world_points_m, float)
    if A.ndim != 2 or A.shape[1] != 3 or A.shape != B.shape:
        raise ValueError(f"point arrays must both be (N, 3); got {A.shape} and {B.shape}")
    n = len(A)
    if n < 3:
        raise ValueError(f"need at least 3 point pairs, got {n}")
    if not (np.isfinite(A).all() and np.isfinite(B).all()):
        raise ValueError("point arrays contain NaN or inf")
    ca, cb = A.mean(0), B.mean(0)
    A0, B0 = A - ca, B - cb
    sv = np.linalg.svd(A0, compute_uv=False)
    if sv[1] < 1e-9 * max(sv[0], 1e-12) or sv[0] < 1e-12:
        raise ValueError("tracker points are collinear or coincident: rotation is undetermined")
    rot, _ = Rotation.align_vectors(B0, A0)      # argmin_R sum |B0_i - R A0_i|^2, det R = +1
    R = rot.as_matrix()
    t = cb - R @ ca
    res = np.linalg.norm(A @ R.T + t - B, axis=1)
    rms = float(np.sqrt(np.mean(res ** 2)))
    outliers = []
    if n >= 4:
        for i in range(n):
            others = np.median(np.delete(res, i))
            if res[i] > outlier_factor * others and res[i] > outlier_floor_m:
                outliers.append(i)
    if outliers:
        warnings.warn(f"calibration pairs {outliers} have residuals "
                      f"{[round(float(res[i]) * 1e3, 3) for i in outliers]} mm, far above the others' "
                      f"(median {float(np.median(res)) * 1e3:.3f} mm); check those keypoints",
                      CalibrationWarning, stacklevel=2)
    return RigidCalibration(R, t, rms, res, tuple(outliers))
