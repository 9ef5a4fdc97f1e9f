"""Benchmark of the controller cores: one FEM-controller solve (4 cables, 0/10/20
contacts, exact mode method and the paper's converted QP (17)), one contact LCP of 24
unknowns, one robot-controller update.

Instances: W = H K^-1 H^T from a random SPD banded stiffness (n = 600 DOF, bandwidth 12,
factored with scipy.linalg.cholesky_banded), H rows shaped like a beam's: the tip
effector on the last DOFs, cables spread over the whole length, contacts local to a
few DOFs at random nodes; a planted complementary (lam_a*, lam_c*) makes the target
reachable; effector rows projected on a 2D plane. Medians over repetitions, each solve
warm-started from the previous step's solution with a slightly moved target (the
closed-loop situation), and cold (no warm start).

FE loop: one FEControlLoop.step on the real FE model (paper catheter, 101 nodes, rigid
S-tube), in closed loop at 100 Hz / 2.4 mm/s after driving the loop (at 25 Hz) to
insertions with no contacts and with ~15-20 contact candidates; median and breakdown.

Run: /work/venv/bin/python tools/bench_controller.py [--reps N] [--no-fe-loop]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.linalg import cho_solve_banded, cholesky_banded

from catheter_drake.fem.constraint_space import ConstraintSpace
from catheter_drake.control.fem_controller import solve_inverse
from catheter_drake.control.lcp import solve_lcp
from catheter_drake.control.robot_controller import RobotController, actuator_jacobian


def banded_instance(rng, n=600, bw=12, n_a=4, n_c=20, k=1e3):
    ab = np.zeros((bw + 1, n))
    for d in range(1, bw + 1):
        ab[bw - d, d:] = rng.standard_normal(n - d) * k / (2 * bw)
    ab[bw] = k * (1.0 + rng.random(n))  # diagonal dominance -> SPD
    c = cholesky_banded(ab, lower=False)
    rows = []
    e = np.zeros((3, n))
    e[:, n - 3:] = np.eye(3)  # tip
    rows.append(e)
    a = np.zeros((n_a, n))
    for i in range(n_a):  # a cable: distributed along the beam
        a[i, :] = rng.standard_normal(n) * np.linspace(0.1, 1, n) / np.sqrt(n)
    rows.append(a)
    cc = np.zeros((n_c, n))
    for j in range(n_c):
        node = rng.integers(0, n - 6)
        cc[j, node:node + 6] = rng.standard_normal(6)
    rows.append(cc)
    H = np.vstack(rows)
    X = cho_solve_banded((c, False), H[3:].T)  # K^-1 H_{a,c}^T
    W = H @ X
    m = 3 + n_a + n_c
    L = 1.0 / k
    d = rng.standard_normal(m) * L
    lam_a = 0.1 + 0.6 * rng.random(n_a)
    act = rng.random(n_c) < 0.5
    lam_c = np.where(act, 0.2 + rng.random(n_c), 0.0)
    gap = np.where(act, 0.0, (0.1 + rng.random(n_c)) * L)
    d[3 + n_a:] = gap - W[3 + n_a:, :n_a] @ lam_a - W[3 + n_a:, n_a:] @ lam_c
    cs3 = ConstraintSpace(W, d, 3, n_a, n_c, rng.standard_normal((n_c, 3)),
                          np.tile([0.0, 0.0, 1.0], (n_c, 1)))
    Pp = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    cs = cs3.project_effector(Pp)
    dd = cs.W_ea @ lam_a + cs.W_ec @ lam_c + cs.delta_e_free
    return cs, cs3, dd


def median_us(f, reps):
    f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return 1e6 * float(np.median(ts))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=60)
    ap.add_argument("--no-fe-loop", action="store_true")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f"{'case':44s} {'median us':>10s}  notes")
    for n_c in (0, 10, 20):
        cs, cs3, dd = banded_instance(rng, n_c=n_c)
        for method in ("modes", "converted"):
            # effort_weight 0 (the default is 1e-10 since issue 12): the figures BENCHMARKS.md
            # tracks for the bare inverse were measured on the paper's objective
            ref = solve_inverse(cs, dd, 1.0, method=method, effort_weight=0.0)
            steps = [dd + 1e-6 * rng.standard_normal(2) * np.abs(dd).max() for _ in range(args.reps)]
            state = {"ws": np.concatenate([ref.lam_a, ref.lam_c]), "k": 0, "err": [], "comp": [],
                     "fail": 0}

            def warm():
                r = solve_inverse(cs, steps[state["k"] % len(steps)], 1.0, method=method,
                                  warm_start=state["ws"], effort_weight=0.0)
                state["k"] += 1
                if r.ok:
                    state["ws"] = np.concatenate([r.lam_a, r.lam_c])
                else:
                    state["fail"] += 1
                state["err"].append(r.tracking_error)
                mc = r.method_complementarity
                state["comp"].append(mc.rel if mc is not None else np.nan)

            tw = median_us(warm, args.reps)
            tc = median_us(lambda: solve_inverse(cs, dd, 1.0, method=method, effort_weight=0.0),
                           max(5, args.reps // 4))
            print(f"inverse {method:9s} n_c={n_c:2d} warm-started          {tw:10.0f}  "
                  f"max err {np.nanmax(state['err']):.1e} m, max method comp rel "
                  f"{np.nanmax(state['comp']) if n_c else 0:.1e}, failed {state['fail']}")
            print(f"inverse {method:9s} n_c={n_c:2d} cold                  {tc:10.0f}")
    # forward contact LCP at 24 unknowns (4 cables position-driven + 20 contacts analogue)
    cs, cs3, dd = banded_instance(rng, n_c=20)
    Wf = cs.W[cs.n_e:]
    Wf = 0.5 * (Wf + Wf.T)
    q = cs.delta_free[cs.n_e:] - np.concatenate([np.full(4, 1e-3), np.zeros(20)])
    r0 = solve_lcp(Wf, q)
    print(f"{'LCP n=24 cold':44s} {median_us(lambda: solve_lcp(Wf, q), args.reps * 5):10.0f}  "
          f"status {r0.status}, rel residual {r0.residual.rel:.1e}")
    print(f"{'LCP n=24 warm (lam0 = previous solution)':44s} "
          f"{median_us(lambda: solve_lcp(Wf, q, lam0=r0.lam), args.reps * 5):10.0f}")
    # robot controller update
    J3 = actuator_jacobian(cs3)
    ctl = RobotController(4, 0.2, 0.002)
    frame = np.eye(3)
    tip = np.array([0.0, 1e-3, -2e-3])
    print(f"{'robot controller update (decoupled)':44s} "
          f"{median_us(lambda: ctl.update(tip, np.zeros(3), frame, J3), args.reps * 10):10.0f}")
    print(f"{'actuator_jacobian (eq. 20, 3x4)':44s} "
          f"{median_us(lambda: actuator_jacobian(cs3), args.reps * 10):10.0f}")

    if not args.no_fe_loop:
        bench_fe_loop(args.reps * 3)


def bench_fe_loop(n_steps):
    from catheter_drake.control.fe_loop import FEControlLoop
    from catheter_drake.fem.model import FEModel

    model = FEModel.from_files("models/catheters/paper_catheter.yaml",
                               "models/environments/paper_rigid_tube.yaml")
    # effort_weight as in every scenario (FELoopConfig's default): the least-tension solution
    loop = FEControlLoop(model, model.environment.centreline, effort_weight=1e-10)
    state = model.rest_state(0.0)
    mem = loop.initial_memory(state)
    ins = 0.0
    for target in (0.04, 0.125):
        while ins < target:  # drive there at 25 Hz
            ins += 2.4e-3 / 25
            r = loop.step(state, ins, mem)
            state, mem = r.state, r.memory
        rows = []
        for _ in range(n_steps):  # then measure at 100 Hz
            ins += 2.4e-3 / 100
            r = loop.step(state, ins, mem)
            state, mem = r.state, r.memory
            rows.append([r.solve_time_s] + [r.timing[k] for k in
                                           ("linearise", "predict_project", "inverse", "apply", "outputs")]
                        + [len(r.lam_c), np.sum(r.lam_c > 0), np.linalg.norm(r.projection.error_2d)])
        a = np.array(rows)
        med = 1e6 * np.median(a[:, :6], axis=0)
        print(f"FEControlLoop.step at {ins * 1e3:.0f} mm (n_c {a[:, 6].min():.0f}-{a[:, 6].max():.0f}, "
              f"active {a[:, 7].min():.0f}-{a[:, 7].max():.0f}): median {med[0]:.0f} us = linearise "
              f"{med[1]:.0f} + predict/project {med[2]:.0f} + inverse {med[3]:.0f} + apply {med[4]:.0f} "
              f"+ outputs {med[5]:.0f}; p95 {1e6 * np.percentile(a[:, 0], 95):.0f} us; "
              f"max plane error {a[:, 8].max():.1e} m")


if __name__ == "__main__":
    main()
