"""Drive-side compensation in the robot loop: backlash (dead-band) inverse and drive rate."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from catheter_drake.control.projection import Projection
from catheter_drake.control.robot_controller import RobotController, backlash_inverse
from catheter_drake.geometry.centreline import Centreline
from catheter_drake.systems.controller import RobotControllerSystem

def backlash(v, y, b):
    """The drive's dead band of total width b (m): the cable y follows the motor v once v
    is b/2 beyond it, else stays."""
    return np.where(v - b / 2 > y, v - b / 2, np.where(v + b / 2 < y, v + b / 2, y))


def test_backlash_inverse_on_reversals_against_the_closed_form():
    """Two cables, commands with reversals and holds: the output is d + b/2 s with s the
    sign of the last nonzero change (0 before any), and the backlash driven by it puts the
    cable exactly on the command from the first motion on."""
    b = np.array([2e-5, 5e-5])
    ds = np.array([[0.0, 0.0], [1e-4, -3e-5], [2e-4, -3e-5], [1.5e-4, 1e-5], [1.5e-4, 2e-5],
                   [1.2e-4, -1e-5], [3e-4, -1e-5]])
    s_expected = np.array([[0, 0], [1, -1], [1, -1], [-1, 1], [-1, 1], [-1, -1], [1, -1]], float)
    prev, s, y = np.zeros(2), np.zeros(2), np.zeros(2)
    for d, se in zip(ds, s_expected):
        cmd, s = backlash_inverse(d, prev, s, b)
        assert np.array_equal(s, se)
        assert np.allclose(cmd, d + 0.5 * b * se, rtol=0, atol=1e-18)
        y = backlash(cmd, y, b)
        assert np.allclose(y, d, rtol=0, atol=1e-18)
        prev = d
    # a reversal jumps the command by the whole play (cable 0 between rows 2 and 3)
    c2, s2 = backlash_inverse(ds[2], ds[1], [1, -1], b)
    c3, _ = backlash_inverse(ds[3], ds[2], s2, b)
    assert np.isclose(c2[0] - c3[0], (ds[2, 0] - ds[3, 0]) + b[0], rtol=0, atol=1e-18)


def test_zero_play_is_the_command():
    d = np.array([1e-4, -2e-4, 0.0])
    cmd, s = backlash_inverse(d, np.zeros(3), np.zeros(3), 0.0)
    assert np.array_equal(cmd, d) and np.array_equal(s, [1.0, -1.0, 0.0])


@pytest.mark.parametrize("arg", ["d", "d_prev", "direction", "play"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_is_rejected(arg, bad):
    kw = {"d": np.zeros(2), "d_prev": np.zeros(2), "direction": np.zeros(2), "play": np.full(2, 1e-5)}
    kw[arg] = np.array([0.0, bad])
    with pytest.raises(ValueError, match=rf"backlash_inverse: {arg} must be 2 finite"):
        backlash_inverse(**kw)


def test_negative_play_is_rejected():
    with pytest.raises(ValueError, match="play must be >= 0"):
        backlash_inverse(np.zeros(2), np.zeros(2), np.zeros(2), -1e-6)


def _system(play):
    curve = Centreline.from_points([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.1, 0.0, 0.0]])
    return RobotControllerSystem(Projection(curve), 0.05, 2, K_P=0.2, K_D=0.0, backlash_play=play)


def _commands(sys_, tips, J):
    sim = Simulator(sys_)
    ctx = sim.get_mutable_context()
    sys_.GetInputPort("J_a").FixValue(ctx, J.ravel())
    sys_.GetInputPort("tip_valid").FixValue(ctx, [1.0])
    sys_.GetInputPort("fe_cable_displacement").FixValue(ctx, np.zeros(2))
    out = []
    for k, tip in enumerate(tips):   # one periodic update (t = 0.05 k) per tip
        sys_.GetInputPort("tip_position").FixValue(ctx, tip)
        sim.AdvanceTo(0.05 * k + 0.025)
        out.append(sys_.GetOutputPort("cable_displacement").Eval(ctx).copy())
    return np.array(out)


def test_system_adds_the_inverse_to_the_law_command():
    """The same measured tips into the system with play 0 (the law) and with play b: the
    second's command is the first's plus b/2 s, s from the law command's own changes (the
    law integrates the uncompensated command, so the compensation does not feed back)."""
    J = np.array([[0.0, 0.0], [10.0, -10.0], [0.0, 5.0]])    # tip (m) per cable m, world
    tips = [np.array([0.05, y, z]) for y, z in [(1e-3, 0.0), (5e-4, 2e-4), (-4e-4, 1e-4), (-4e-4, 1e-4),
                                                 (3e-4, -2e-4), (2e-4, -1e-4)]]
    b = 3e-5
    law = _commands(_system(0.0), tips, J)
    comp = _commands(_system(b), tips, J)
    s, prev = np.zeros(2), np.zeros(2)
    for d, c in zip(law, comp):
        s = np.where(d > prev, 1.0, np.where(d < prev, -1.0, s))
        assert np.allclose(c, d + b / 2 * s, rtol=0, atol=1e-15)
        prev = d
    assert np.any(np.diff(np.sign(np.diff(law[:, 0]))) != 0)   # the sequence has a reversal


@pytest.mark.parametrize("bad", [-1e-5, np.nan, np.inf])
def test_bad_play_in_the_system_is_rejected(bad):
    with pytest.raises(ValueError, match="backlash_play must be a finite value >= 0"):
        _system(bad)


# ---------------------------------------------------------------- drive rate (drive_step)
J4 = np.array([[0.0, 0.0, 0.0, 0.0], [8.0, 1.0, -8.0, -1.0], [1.0, 9.0, -1.0, -9.0]])  # tip m per cable m


def _first_update(**kw):
    rc = RobotController(4, K_P=0.2, K_D=0.0, pairs=[(0, 2), (1, 3)], slack_margin=1e-5, **kw)
    tip, P = np.array([0.0, 2e-3, -1e-3]), np.zeros(3)
    taut = np.array([5e-4, 2e-4, 5e-4, 2e-4])
    return rc.update(tip, P, np.eye(3), J4, taut=taut), tip - P, taut


def test_drive_step_scales_the_whole_change_against_the_closed_form():
    """First update from d = 0: pretension offsets (t_i + t_j) / 2 - margin on each pair
    plus the law's u = -K_P J^+ e (J full rank: the exact pseudo-inverse); with drive_step
    the sum is scaled by max |du| / drive_step, its direction kept."""
    free, e, taut = _first_update()
    J = J4[1:3]
    u = -0.2 * np.linalg.pinv(J) @ e[1:3]
    off = np.repeat([0.5 * (taut[0] + taut[2]) - 1e-5, 0.5 * (taut[1] + taut[3]) - 1e-5], 2)[[0, 2, 1, 3]]
    assert np.allclose(free, off + u, rtol=0, atol=1e-15)
    step = 2e-4
    limited, _, _ = _first_update(drive_step=step)
    r = np.max(np.abs(off + u)) / step
    assert r > 1.5
    assert np.allclose(limited, (off + u) / r, rtol=0, atol=1e-15)
    wide, _, _ = _first_update(drive_step=1e-2)    # not binding: the command unchanged
    assert np.array_equal(wide, free)


@pytest.mark.parametrize("bad", [0.0, -1e-4, np.nan, np.inf])
def test_bad_drive_step_is_rejected(bad):
    with pytest.raises(ValueError, match="drive_step must be finite values > 0"):
        RobotController(4, drive_step=bad)
