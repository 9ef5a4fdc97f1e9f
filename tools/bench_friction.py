"""Speed of the forward solve with contact friction against the frictionless one (issue 15).

The paper's catheter re-meshed to 21 nodes (20 elements), 4 position-controlled cables at
zero displacement, under gravity, lying on a rigid floor (one contact sample per node: 20
loaded contacts, the clamped base's the 21st, open) and pushed along it by an insertion
step: once frictionless, once with mu on the floor (20 sliding contacts, 42 tangential
rows). Timed alternately, call by call, on the same state and inputs (the machine's drift
is then common to both): one real-time step (``FEModel.step``: linearisation, forward
solve, update) and the forward force solve alone on one linearisation (``FEModel._forces``:
the bound-constrained LCP, or the Coulomb solver of ``control.friction``), warm-started as
the step is (from the state's last normal forces; the frictionless rest state has no
tangential ones) and cold. Medians and their ratio.

    python -m tools.bench_friction [--nodes 21] [--mu 0.3] [--insertion 1e-4] [--reps 200]
"""
from __future__ import annotations

import argparse
import dataclasses
import platform
import subprocess
import time

import numpy as np

from catheter_drake.fem.catheter import load_catheter
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.geometry.environment import Environment, EnvironmentSpec
from catheter_drake.resources import model_path
from catheter_drake.yamlio import from_dict


def floor(radius: float, mu: float) -> Environment:
    """The plane z = -radius (the straight catheter's underside), Coulomb coefficient mu."""
    ob = {"kind": "plane", "point": [0.0, 0.0, -radius], "normal": [0.0, 0.0, 1.0], "friction": mu}
    return Environment.from_spec(from_dict(EnvironmentSpec, {"name": "floor", "obstacles": [ob]}))


def _interleaved(fa, fb, reps: int) -> tuple[float, float]:
    fa(), fb()
    ta, tb = [], []
    for _ in range(reps):
        t0 = time.perf_counter()
        fa()
        t1 = time.perf_counter()
        fb()
        t2 = time.perf_counter()
        ta.append(t1 - t0)
        tb.append(t2 - t1)
    return float(np.median(ta)), float(np.median(tb))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, default=21)
    ap.add_argument("--mu", type=float, default=0.3)
    ap.add_argument("--insertion", type=float, default=1e-4, help="insertion step (m)")
    ap.add_argument("--reps", type=int, default=200)
    a = ap.parse_args(argv)
    spec = dataclasses.replace(load_catheter(model_path("catheters", "paper_catheter.yaml")), nodes=a.nodes,
                               gravity=[0.0, 0.0, -9.81])
    radius = float(FEModel.from_spec(spec).sections.radius.max())
    m0 = FEModel.from_spec(spec, floor(radius, 0.0), contact_samples_per_element=1)
    mf = FEModel.from_spec(spec, floor(radius, a.mu), contact_samples_per_element=1)
    s0 = m0.solve(m0.rest_state(0.0), Inputs(insertion=0.0), tol=1e-10).state  # resting on the floor
    inp = Inputs(insertion=a.insertion, cable_displacements=np.zeros(m0.n_cables))
    r0, rf = m0.step(s0, inp), mf.step(s0, inp)
    loaded = int((r0.lam_c > 0).sum())
    modes = np.bincount(rf.contact_mode, minlength=3)
    t_step0, t_stepf = _interleaved(lambda: m0.step(s0, inp), lambda: mf.step(s0, inp), a.reps)
    s = m0._with_insertion(s0, inp)
    lin0, linf = m0._linearise(s, inp, anchor=s0), mf._linearise(s, inp, anchor=s0)
    w0, wf = m0._warm_start(s, lin0), mf._warm_start(s, linf)  # as step does: the state's last forces
    t_f0, t_ff = _interleaved(lambda: m0._forces(lin0, inp, w0), lambda: mf._forces(linf, inp, wf), a.reps)
    t_c0, t_cf = _interleaved(lambda: m0._forces(lin0, inp), lambda: mf._forces(linf, inp), a.reps)
    cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model = next((ln.split(":", 1)[1].strip() for ln in cpu.splitlines() if ln.startswith("Model name")),
                 platform.processor())
    print(f"machine: {model}; load: {subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()}")
    print(f"N={a.nodes}, {r0.contacts.count} contacts ({loaded} loaded), mu={a.mu}: modes open/stick/slip "
          f"{modes.tolist()}, "
          f"friction residual {rf.friction_residual:.2e}, reps {a.reps} (interleaved medians)")
    print(f"step:         frictionless {t_step0 * 1e3:8.3f} ms   friction {t_stepf * 1e3:8.3f} ms   "
          f"ratio {t_stepf / t_step0:5.2f}")
    print(f"forward solve, warm (normal forces of the last solve): frictionless {t_f0 * 1e3:8.3f} ms   "
          f"friction {t_ff * 1e3:8.3f} ms   ratio {t_ff / t_f0:5.2f}")
    print(f"forward solve, cold: frictionless {t_c0 * 1e3:8.3f} ms   friction {t_cf * 1e3:8.3f} ms   "
          f"ratio {t_cf / t_c0:5.2f}")


if __name__ == "__main__":
    main()
