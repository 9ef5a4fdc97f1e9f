"""SVD rigid registration against a known transform."""
import warnings

import numpy as np
import pytest

from catheter_drake.devices.aurora.calibration import CalibrationWarning, RigidCalibration, fit_rigid


def rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K  # Rodrigues


R_TRUE = rot([1, 2, 3], 0.7)
T_TRUE = np.array([0.12, -0.05, 0.3])
# seven keypoints in the tracker frame (m), as the paper's registration used
PTS = np.array([[0.0, 0.0, -0.1], [0.05, 0.0, -0.12], [0.0, 0.06, -0.15], [0.04, 0.05, -0.2],
                [-0.03, 0.02, -0.18], [0.02, -0.04, -0.11], [-0.05, -0.05, -0.16]])


def test_exact_pairs_recover_the_transform():
    cal = fit_rigid(PTS, PTS @ R_TRUE.T + T_TRUE)
    assert np.allclose(cal.rotation, R_TRUE, atol=1e-12)
    assert np.allclose(cal.translation_m, T_TRUE, atol=1e-12)
    assert cal.rms_residual_m < 1e-12 and cal.outliers == ()


def test_three_pairs_suffice_and_rotation_is_proper_even_for_a_mirror():
    cal = fit_rigid(PTS[:3], PTS[:3] @ R_TRUE.T + T_TRUE)
    assert np.allclose(cal.rotation, R_TRUE, atol=1e-10)
    mirrored = PTS * np.array([1, 1, -1])  # no rotation maps PTS to this
    cal = fit_rigid(PTS, mirrored)
    assert np.linalg.det(cal.rotation) == pytest.approx(1.0)
    assert cal.rms_residual_m > 1e-3


def test_noisy_pairs_rms_matches_noise_level():
    rng = np.random.default_rng(1)
    sigma = 0.3e-3  # 0.3 mm per coordinate
    world = PTS @ R_TRUE.T + T_TRUE + rng.normal(0, sigma, PTS.shape)
    cal = fit_rigid(PTS, world)
    # expected RMS of least-squares residuals: sigma*sqrt(3 - 6/N) per point (6 dof fitted from 3N values)
    assert 0.3 * sigma * np.sqrt(3) < cal.rms_residual_m < 2.0 * sigma * np.sqrt(3)
    assert np.degrees(np.arccos((np.trace(cal.rotation.T @ R_TRUE) - 1) / 2)) < 1.0


def test_outlier_pair_warns():
    world = PTS @ R_TRUE.T + T_TRUE
    world[4] += [0.004, 0, 0]  # a 4 mm keypoint mistake
    world += np.random.default_rng(2).normal(0, 0.1e-3, world.shape)
    with pytest.warns(CalibrationWarning, match=r"\[4\]"):
        cal = fit_rigid(PTS, world)
    assert cal.outliers == (4,)


def test_bad_input_is_rejected_with_reason():
    with pytest.raises(ValueError, match="at least 3"):
        fit_rigid(PTS[:2], PTS[:2])
    with pytest.raises(ValueError, match="collinear"):
        line = np.outer(np.arange(4.0), [1, 0, 0])
        fit_rigid(line, line)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        fit_rigid(PTS, PTS[:, :2])
    with pytest.raises(ValueError, match="proper rotation"):
        RigidCalibration(np.diag([1.0, 1.0, -1.0]), np.zeros(3))


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_save_load_roundtrip(tmp_path, suffix):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cal = fit_rigid(PTS, PTS @ R_TRUE.T + T_TRUE)
    path = tmp_path / f"cal{suffix}"
    cal.save(path)
    back = RigidCalibration.load(path)
    p = np.array([0.01, 0.02, -0.15])
    assert np.allclose(back.apply(p), R_TRUE @ p + T_TRUE, atol=1e-12)
    bad = tmp_path / "bad.json"
    bad.write_text('{"rotation": [[1,0,0],[0,1,0],[0,0,1]], "translation_m": [0,0,0], "scale": 2}')
    with pytest.raises(ValueError, match="unknown keys"):
        RigidCalibration.load(bad)
