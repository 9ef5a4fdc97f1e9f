"""Static demo: the paper's catheter bent by its cables inside the paper's S-shaped tube.

Prints the equilibrium (tip, cable displacements, contact forces) and writes a
matplotlib figure of the XZ plane. Usage::

    catheter-static-demo [--insertion 0.06] [--tension 2.0] [--cable 3] [--out out/static_demo.png]

Arguments are checked against the model before anything runs (insertion within the
catheter's length, in metres; tension within the cable's limit; an existing cable): a bad
one ends with one ``error:`` line, exit status 2, nothing written.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from catheter_drake.cli.common import Parser, UsageError, guard, number
from catheter_drake.files import atomic_path
from catheter_drake.fem.catheter import CatheterSpec, load_catheter
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.resources import models_dir

MODELS = models_dir()


CATHETER = MODELS / "catheters" / "paper_catheter.yaml"


def load_model() -> FEModel:
    return FEModel.from_files(CATHETER, MODELS / "environments" / "paper_rigid_tube.yaml")


def check_arguments(spec: CatheterSpec, insertion: float, tension: float, cable: int) -> None:
    """UsageError unless the catheter file ``spec`` has the cable, 0 <= tension <= its
    max_tension (N) and 0 <= insertion <= the catheter's length (m). Needs no model, so a
    bad argument is reported before any kernel compiles."""
    names = [c.name for c in spec.cables]
    n = len(names)
    if not 0 <= cable < n:
        raise UsageError(f"--cable {cable}: the catheter has cables 0..{n - 1} ({', '.join(names)})")
    t_max = spec.cables[cable].max_tension
    if not (np.isfinite(tension) and 0 <= tension <= t_max):
        raise UsageError(f"--tension {tension:g}: must be in [0, {t_max:g}] N (max_tension of {names[cable]})")
    L = sum(s.length for s in spec.segments)
    if not (np.isfinite(insertion) and 0 <= insertion <= L):
        hint = f"; if {insertion:g} is in mm, write {insertion * 1e-3:g}" if 0 <= insertion * 1e-3 <= L else ""
        raise UsageError(f"--insertion {insertion:g}: must be in [0, {L:g}] m, the catheter's length "
                         f"(lengths are in metres{hint})")


def run(insertion: float, tension: float, cable: int, out: Path | None, model: FEModel | None = None) -> dict:
    model = load_model() if model is None else model
    check_arguments(model.spec, insertion, tension, cable)
    T = np.zeros(model.n_cables)
    T[cable] = tension
    # Insert first, then pull the cable (continuation keeps each solve well inside Newton's basin).
    state = model.rest_state(0.0)
    steps = max(1, int(np.ceil(insertion / 0.01)))
    for j in range(1, steps + 1):
        r = model.solve(state, Inputs(insertion=insertion * j / steps), tol=1e-8)
        state = r.state
    r = model.solve(state, Inputs(insertion=insertion, cable_tensions=T), tol=1e-8, load_steps=4)
    if not r.converged:
        raise SystemExit(f"error: equilibrium not reached: {r.status} (residual {r.residual:.3g} N)")
    tip = model.tip_position(r.state)
    active = r.lam_c > 1e-6
    print(f"catheter: {model.spec.name}, {model.n_nodes} nodes, length {model.length * 1e3:.1f} mm")
    print(f"insertion {insertion * 1e3:.1f} mm, tension on {model.cables.names[cable]}: {tension:.3f} N")
    print(f"equilibrium in {r.iterations} iterations, residual {r.residual:.2e} N, "
          f"complementarity {r.complementarity_rel:.1e} (relative)")
    print("tip position (mm):", np.array2string(tip * 1e3, precision=3))
    print("cable displacements (mm):", np.array2string(model.cable_displacements(r.state) * 1e3, precision=4))
    print(f"contacts: {active.sum()} active of {r.contacts.count} candidates")
    for i in np.nonzero(active)[0]:
        pt = r.contacts.point[i] * 1e3
        print(f"  at x={pt[0]:7.2f} y={pt[1]:6.2f} z={pt[2]:7.2f} mm  force {r.lam_c[i] * 1e3:8.3f} mN  "
              f"normal {np.array2string(r.contacts.normal[i], precision=3)}")
    if out is not None:
        _plot(model, r, out)
        print(f"figure written to {out}")
    return {"tip": tip, "lam_c": r.lam_c, "result": r}


def _plot(model, r, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cl = model.environment.centreline
    s = np.linspace(0.0, cl.length, 400)
    c = cl.point(s)
    t = cl.tangent(s)
    nrm = np.column_stack([-t[:, 2], np.zeros_like(s), t[:, 0]])  # in-plane normal (XZ)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    rad = model.environment.tube.radius(s)
    fig, ax = plt.subplots(figsize=(9, 5))
    for sign in (1, -1):
        wall = c + sign * rad[:, None] * nrm
        ax.plot(wall[:, 0] * 1e3, wall[:, 2] * 1e3, color="0.4", lw=2)
    ax.plot(c[:, 0] * 1e3, c[:, 2] * 1e3, "--", color="0.6", lw=1, label="tube centreline")
    p = r.state.p
    ax.plot(p[:, 0] * 1e3, p[:, 2] * 1e3, "-", color="tab:blue", lw=3.5, label="catheter")
    bend = model.spec.elements_per_segment()[0] if model.spec else 0
    ax.plot(p[bend:, 0] * 1e3, p[bend:, 2] * 1e3, "-", color="tab:orange", lw=3.5, label="bending section")
    active = r.lam_c > 1e-6
    if active.any():
        scale = 15.0 / max(r.lam_c.max(), 1e-9)  # mm per N
        for pt, n, f in zip(r.contacts.point[active], r.contacts.normal[active], r.lam_c[active]):
            ax.annotate("", xy=(pt[0] * 1e3, pt[2] * 1e3),
                        xytext=(pt[0] * 1e3 - n[0] * f * scale, pt[2] * 1e3 - n[2] * f * scale),
                        arrowprops=dict(arrowstyle="->", color="tab:red", lw=1.5))
        ax.plot([], [], color="tab:red", label=f"contact forces (max {r.lam_c.max() * 1e3:.0f} mN)")
    ax.set_aspect("equal")
    ax.set_xlabel("X (mm)")
    ax.set_ylabel("Z (mm)")
    ax.set_title("Catheter bent by a cable inside the rigid S-tube (static equilibrium)")
    ax.legend(loc="lower left", fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=120, format=out.suffix.lstrip(".") or "png")
    plt.close(fig)


@guard
def main(argv=None) -> int:
    ap = Parser(prog="catheter-static-demo", description=__doc__)
    ap.add_argument("--insertion", type=number(unit="m"), default=0.06, help="insertion in m (default 0.06)")
    ap.add_argument("--tension", type=number(0, unit="N"), default=1.0, help="cable tension in N (default 1.0)")
    ap.add_argument("--cable", type=number(integer=True), default=3,
                    help="cable index 0..3 (default 3: bends towards -z)")
    ap.add_argument("--out", type=Path, default=Path("out/static_demo.png"))
    a = ap.parse_args(argv)
    if a.out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise UsageError(f"--out {a.out}: the figure must be a .png, .pdf or .svg file")
    check_arguments(load_catheter(CATHETER), a.insertion, a.tension, a.cable)
    run(a.insertion, a.tension, a.cable, a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
