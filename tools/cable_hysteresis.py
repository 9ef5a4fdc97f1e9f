"""Tendon-sheath hysteresis: bend angle against cable tension and displacement over a
pull-release cycle, and the loop's width against the cable friction mu_c.

The paper catheter (models/catheters/paper_catheter.yaml) in free space, cable_1 position
controlled as the simulated robot's drives do (one FE time step per period, the
displacement ramped at ``--speed`` up to ``--pull`` and back to 0), for each mu_c of
``--mu``. The bend angle is the tip tangent's angle from the insertion axis.

Width: the largest difference between the release and the pull branches' bend angles at
equal actuator tension (the cable rubs in its lumen, so the same tension bends more on the
way back; for a uniform section the two branches are ln(1 + mu c L)/mu and
-ln(1 - mu c L)/mu, c = T r / EI). Against displacement the cable is inextensible, so its
displacement is the shape's path shortening: the branches coincide (the loop a real robot
shows against the motor's position comes from the cable's stretch, not modelled here).

    python -m tools.cable_hysteresis [--mu 0 0.05 0.1 0.2 0.3] [--out out/hysteresis]

Writes ``cable_hysteresis.png`` / ``.pdf`` and prints the widths.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from catheter_drake.fem.catheter import load_catheter
from catheter_drake.fem.model import FEModel, Inputs

ROOT = Path(__file__).resolve().parents[1]
CATHETER = ROOT / "models" / "catheters" / "paper_catheter.yaml"


def paper_model(mu: float) -> FEModel:
    """The paper catheter, free space, cable_1 with friction ``mu`` (the others none)."""
    spec = load_catheter(CATHETER)
    cables = [replace(c, friction=mu) if k == 0 else c for k, c in enumerate(spec.cables)]
    return FEModel.from_spec(replace(spec, cables=cables))


def bend_angle(model: FEModel, state) -> float:
    """Angle (rad) between the tip tangent and the insertion axis."""
    t = state.R[-1][:, 0]
    return math.acos(max(-1.0, min(1.0, float(t @ model.axis))))


def pull_release_cycle(model: FEModel, pull: float, speed: float, rate: float, cable: int = 0):
    """Displacement ramp 0 -> ``pull`` -> 0 (m, at ``speed`` m/s, one FE step each 1 / ``rate``
    s) on ``cable``. Returns (displacement (m), tension (N), bend angle (rad), n_pull): one
    sample per step, the first n_pull on the way out."""
    n = max(1, int(round(pull / speed * rate)))
    ramp = np.concatenate([np.linspace(0.0, pull, n + 1)[1:], np.linspace(pull, 0.0, n + 1)[1:]])
    s = model.rest_state()
    u = np.zeros(model.n_cables)
    out = np.empty((ramp.size, 3))
    for i, d in enumerate(ramp):
        u[cable] = d
        r = model.step(s, Inputs(cable_displacements=u))
        s = r.state
        out[i] = model.cable_displacements(s)[cable], r.lam_a[cable], bend_angle(model, s)
    return out[:, 0], out[:, 1], out[:, 2], n


def loop_width(T: np.ndarray, theta: np.ndarray, n_pull: int) -> float:
    """Largest release-minus-pull bend angle (rad) at equal tension, over the tensions both
    branches cover (each branch made monotonic in tension first)."""
    Tp, ap = T[:n_pull], theta[:n_pull]
    Tr, ar = T[n_pull:][::-1], theta[n_pull:][::-1]
    Tp, ap = np.maximum.accumulate(Tp), ap
    Tr = np.maximum.accumulate(Tr)
    lo, hi = max(Tp.min(), Tr.min()), min(Tp.max(), Tr.max())
    if not hi > lo:
        return 0.0
    grid = np.linspace(lo, hi, 200)[1:-1]
    return float(np.max(np.interp(grid, Tr, ar) - np.interp(grid, Tp, ap)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mu", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3])
    ap.add_argument("--pull", type=float, default=0.004, help="largest cable displacement (m)")
    ap.add_argument("--speed", type=float, default=0.005, help="drive speed (m/s)")
    ap.add_argument("--rate", type=float, default=200.0, help="FE steps per second")
    ap.add_argument("--out", type=Path, default=Path("out/hysteresis"))
    a = ap.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (axT, axd, axw) = plt.subplots(1, 3, figsize=(13, 4))
    widths, widths_d = [], []
    for mu in a.mu:
        d, T, th, n = pull_release_cycle(paper_model(mu), a.pull, a.speed, a.rate)
        w = loop_width(T, th, n)
        wd = loop_width(d, th, n)
        widths.append(w)
        widths_d.append(wd)
        print(f"mu_c = {mu:<5g} width vs tension {math.degrees(w):7.3f} deg   vs displacement "
              f"{math.degrees(wd):8.5f} deg   largest tension {T.max():.3f} N")
        line, = axT.plot(T, np.degrees(th), label=f"$\\mu_c$ = {mu:g}")
        axd.plot(d * 1e3, np.degrees(th), color=line.get_color())
    axT.set(xlabel="actuator tension (N)", ylabel="bend angle (deg)", title="bend vs tension")
    axd.set(xlabel="cable displacement (mm)", ylabel="bend angle (deg)", title="bend vs displacement")
    axw.plot(a.mu, np.degrees(widths), "o-", label="vs tension")
    axw.plot(a.mu, np.degrees(widths_d), "s--", label="vs displacement")
    axw.set(xlabel="$\\mu_c$", ylabel="loop width (deg)", title="width of the loop")
    axT.legend()
    axw.legend()
    fig.text(0.01, 0.01, "Paper catheter, free space, cable_1 pulled to %.1f mm and released at %.1f mm/s "
             "(one FE step per %.0f ms). Width: release minus pull bend at equal tension." %
             (a.pull * 1e3, a.speed * 1e3, 1e3 / a.rate), fontsize=8)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    a.out.mkdir(parents=True, exist_ok=True)
    for ext in ("png", "pdf"):
        tmp = a.out / f".cable_hysteresis.{ext}.tmp"
        fig.savefig(tmp, format=ext, dpi=120)
        tmp.replace(a.out / f"cable_hysteresis.{ext}")
    print(f"wrote {a.out / 'cable_hysteresis.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
