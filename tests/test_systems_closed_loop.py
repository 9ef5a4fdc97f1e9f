"""A short closed-loop run: the simulated (mismatched, noisy) robot reaches the
trajectory and stays near it; the run log records it.

Set-up: the catheter straight at insertion 85 mm in free space (models/scenarios/
contact_force_rod.yaml without contact: the target line is 6 mm below the straight tip,
which bends the distal section without touching the post), mismatch on, tracker noise
0.3 mm RMS, 2 % dropped frames, K_P = 0.2, K_D = 0.002 at 20 Hz.

Bound: the incremental PD with an exact Jacobian contracts the error by (1 - K_P) per
tracker frame, so 6 mm falls below 0.1 mm after log(0.1/6)/log(0.8) = 18 frames (0.9 s);
the 20 % Jacobian mismatch slows this by at most a factor of order 1, so we allow 3 s.
After that the error is set by the noise the controller feeds back: per axis a first-order
loop e_k+1 = (1 - K_P) e_k + K_P n_k with noise sigma = 0.3 mm / sqrt 3 = 0.17 mm gives a
stationary true-error standard deviation sigma sqrt(K_P / (2 - K_P)) = 0.058 mm per axis;
over 20 samples the bending-plane maximum stays below ~4 standard deviations of the 2D
norm, and stepper quantisation adds < 0.05 mm (10 um cable steps times a tip/cable gain
below 5). We assert max < 0.5 mm in [3, 4] s: a ~2x margin over those sources, far below
the 6 mm start.
"""
import numpy as np

from catheter_drake.scenario import load_scenario
from catheter_drake.systems.logger import read_log
from catheter_drake.systems.run import run_scenario


def test_closed_loop_reaches_and_holds_the_trajectory(tmp_path):
    sc = load_scenario("contact_force_rod", {"trajectory.start": "[0.0, 0.0, -0.006]"})
    r = run_scenario(sc, tmp_path, duration=4.0, progress=False)
    header, samples, end = read_log(r.log_path)
    assert header["scenario"] == "contact_force_rod" and end is not None
    t = np.array([s["t"] for s in samples])
    tip = np.array([s["sim_tip_position"] for s in samples])
    err = np.hypot(tip[:, 1], tip[:, 2] + 0.006)       # bending-plane distance to the line z = -6 mm, y = 0
    assert err[0] > 5.5e-3                             # starts 6 mm off (straight catheter)
    late = t >= 3.0
    assert late.sum() >= 15
    assert err[late].max() < 0.5e-3, err[late].max()
    # the simulated robot was not in contact and the FE model agrees
    assert max(sum(s["sim_contact_forces"]["magnitudes"]) for s in samples) == 0.0
    assert r.summary["fe_failures"] == 0 and r.summary["plant_failures"] == 0
