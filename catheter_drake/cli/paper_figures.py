"""The paper's experiments in simulation: figures and tables from the run logs.

    python -m catheter_drake.cli.paper_figures --runs out/paper [--table1] [--out out/paper]

Reads the logs written by ``catheter_drake.cli.run_scenario`` into ``--runs`` and writes:

* ``fig5_tracking_xz_xy.png``: true tip trajectories in the XZ and XY planes at 0.6, 1.2 and
  2.4 mm/s beside the desired trajectory (paper Fig. 5);
* ``fig6_tracking_error.png``: bending-plane error over time (paper Fig. 6), pure PD and
  with feed-forward;
* ``fig7_positioning.png``: positioning convergence at 60 and 166 mm (paper Fig. 7);
* ``fig1_coupling.png``: decoupled vs coupled control in the 1.2 mm/s tracking experiment
  (``tracking_rigid_1p2`` and ``coupled_tracking_rigid_1p2``): error and cable commands
  over time (the coupling problem of the paper's Section III.A);
* ``summary.md``: max / mean / final errors of every run found (printed too);
* with ``--table1``: runs the nine contact-force cases of ``contact_force_rod`` and writes
  ``table1_contact_force.md`` / ``.json`` (estimated = controller FE model, reference =
  the simulated mismatched robot, both averaged over the last second of each case).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from catheter_drake.control.projection import Projection
from catheter_drake.scenario import load_scenario
from catheter_drake.systems.logger import read_log
from catheter_drake.cli.run_scenario import parse_sets

SPEEDS = (("0p6", "0.6 mm/s", 2.0), ("1p2", "1.2 mm/s", 3.2), ("2p4", "2.4 mm/s", 4.8))


def load_run(runs: Path, name: str):
    p = runs / f"{name}.log.jsonl"
    if not p.exists():
        return None
    _, samples, _ = read_log(p)
    return samples


def true_error(scenario_name: str, samples, overrides=None):
    sc = load_scenario(scenario_name, overrides)
    traj = sc.build_trajectory(sc.load_environment())
    proj = Projection(traj, sc.trajectory.window)
    s_hint, e = None, []
    for r in samples:
        pf = proj.project(np.asarray(r["sim_tip_position"]), s_hint)
        s_hint = pf.s
        e.append(np.linalg.norm(pf.error_2d))
    return np.array([r["t"] for r in samples]), np.array(e), traj


def figures(runs: Path, out: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    # Fig. 5
    fig, ax = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    traj = None
    for key, label, _ in SPEEDS:
        s = load_run(runs, f"tracking_rigid_{key}")
        if s is None:
            continue
        tip = 1e3 * np.array([r["sim_tip_position"] for r in s])
        ax[0].plot(tip[:, 0], tip[:, 2], label=label, lw=1)
        ax[1].plot(tip[:, 0], tip[:, 1], label=label, lw=1)
        if traj is None:
            traj = load_scenario(f"tracking_rigid_{key}").build_trajectory(
                load_scenario(f"tracking_rigid_{key}").load_environment())
    if traj is not None:
        P = 1e3 * np.asarray(traj.point(np.linspace(0, traj.length, 300)))
        ax[0].plot(P[:, 0], P[:, 2], "k--", lw=1, label="desired")
        ax[1].plot(P[:, 0], P[:, 1], "k--", lw=1, label="desired")
    ax[0].set_ylabel("Z (mm)"); ax[1].set_ylabel("Y (mm)"); ax[1].set_xlabel("X (mm)")
    ax[0].set_title("Tip trajectory in XZ and XY (simulated robot, mismatched, paper gains)")
    ax[0].legend(fontsize=8); ax[1].set_ylim(-3, 3)
    fig.tight_layout(); fig.savefig(out / "fig5_tracking_xz_xy.png", dpi=120); plt.close(fig)
    # Fig. 6
    fig, ax = plt.subplots(1, 1, figsize=(8, 4))
    for key, label, _ in SPEEDS:
        for suffix, ls in (("", "-"), ("_ff", ":")):
            s = load_run(runs, f"tracking_rigid_{key}{suffix}")
            if s is None:
                continue
            t, e, _ = true_error(f"tracking_rigid_{key}", s)
            ax.plot(t, 1e3 * e, ls, lw=1, label=label + (" + feed-forward" if suffix else ""))
    ax.set_xlabel("time (s)"); ax.set_ylabel("bending-plane error (mm)"); ax.legend(fontsize=8)
    ax.set_title("Tracking error (true tip), rigid S-tube")
    fig.tight_layout(); fig.savefig(out / "fig6_tracking_error.png", dpi=120); plt.close(fig)
    # Fig. 7
    fig, ax = plt.subplots(1, 1, figsize=(7, 4))
    for name, label in (("positioning_60mm", "catheter length 60 mm"), ("positioning_166mm", "catheter length 166 mm")):
        s = load_run(runs, name)
        if s is None:
            continue
        sc = load_scenario(name)
        t, e, _ = true_error(name, s)
        k = t >= sc.robot_loop.start_time
        ax.plot(t[k] - sc.robot_loop.start_time, 1e3 * e[k], lw=1, label=label)
    ax.set_xlabel("time since the controller started (s)"); ax.set_ylabel("error (mm)")
    ax.set_yscale("log"); ax.legend(); ax.set_title("Positioning at a fixed point")
    fig.tight_layout(); fig.savefig(out / "fig7_positioning.png", dpi=120); plt.close(fig)
    # decoupled vs coupled (Section III.A, Fig. 1)
    runs_c = [(name, label, load_run(runs, name)) for name, label in
              (("tracking_rigid_1p2", "decoupled"), ("coupled_tracking_rigid_1p2", "coupled"))]
    if all(r[2] is not None for r in runs_c):
        fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for (name, label, smp), ls in zip(runs_c, ("-", "--")):
            t, e, _ = true_error(name, smp)
            ax[0].plot(t, 1e3 * e, ls, lw=1, label=label)
            cmd = 1e3 * np.array([r["cable_displacement"] for r in smp])
            for i in range(cmd.shape[1]):
                ax[1].plot(t, cmd[:, i], ls, lw=1, color=f"C{i}", label=f"{label}, cable {i + 1}")
        ax[0].set_ylabel("bending-plane error (mm)"); ax[0].legend(fontsize=8)
        ax[0].set_title("Decoupled vs coupled control, rigid S-tube at 1.2 mm/s")
        ax[1].set_ylabel("cable command (mm)"); ax[1].set_xlabel("time (s)"); ax[1].legend(fontsize=7, ncol=2)
        fig.tight_layout(); fig.savefig(out / "fig1_coupling.png", dpi=120); plt.close(fig)


def summary_table(runs: Path, out: Path) -> str:
    rows = ["| run | true max (mm) | true mean | true straight-part mean | true final | measured max | "
            "real-time factor |", "|---|---|---|---|---|---|---|"]
    for p in sorted(runs.glob("*.summary.json")):
        s = json.loads(p.read_text())
        tr, me = s["true"], s["measured"]
        rows.append(f"| {s['scenario']} | {1e3 * tr['max']:.2f} | {1e3 * tr['mean']:.2f} | "
                    f"{1e3 * tr.get('straight_mean', float('nan')):.2f} | {1e3 * tr['final']:.3f} | "
                    f"{1e3 * me['max']:.2f} | {s['realtime_factor']:.2f} |")
        if "target" in s:
            rows[-1] += f" (to target: max {1e3 * s['target']['max']:.2f}, final {1e3 * s['target']['final']:.2f} mm)"
    text = "\n".join(rows)
    (out / "summary.md").write_text(text + "\n")
    return text


def table1(out: Path, duration: float | None = None, overrides: dict | None = None, tag: str = ""):
    """The nine cases of ``contact_force_rod`` (with ``overrides`` applied to each), written
    as ``table1_contact_force<tag>.md`` / ``.json``."""
    from catheter_drake.systems.run import run_scenario
    overrides = dict(overrides or {})
    base = load_scenario("contact_force_rod", overrides)
    rows, res = [], []
    for case in base.contact_cases:
        ov = {**overrides, "insertion.start": case.insertion, "insertion.stop": case.insertion,
              "trajectory.start": f"[0.0, 0.0, {case.target_z}]"}
        sc = load_scenario("contact_force_rod", ov)
        sc.name = f"contact_force{tag}_{case.name}"
        r = run_scenario(sc, out / "table1", duration=duration, progress=False)
        _, samples, _ = read_log(r.log_path)
        t = np.array([x["t"] for x in samples])
        last = t >= t[-1] - 1.0
        est = np.mean([sum(x["contact_forces"]["magnitudes"]) for x, k in zip(samples, last) if k])
        ref = np.mean([sum(x["sim_contact_forces"]["magnitudes"]) for x, k in zip(samples, last) if k])
        agree = 1.0 - abs(est - ref) / ref if ref > 0 else float("nan")
        res.append(dict(case=case.name, insertion=case.insertion, target_z=case.target_z, estimated_N=est,
                        reference_N=ref, agreement=agree, final_error_m=r.summary["true"]["final"]))
        rows.append(f"| {case.name} | {1e3 * case.insertion:.0f} | {1e3 * case.target_z:.0f} | {1e3 * ref:.1f} | "
                    f"{1e3 * est:.1f} | {100 * agree:.1f} % | {1e3 * r.summary['true']['final']:.2f} |")
        print(rows[-1], flush=True)
    ok = [x["agreement"] for x in res if x["agreement"] == x["agreement"]]
    text = ("| case | insertion (mm) | target z (mm) | reference (sim. robot) mN | estimated (FE) mN | "
            "agreement | final tip error (mm) |\n|---|---|---|---|---|---|---|\n" + "\n".join(rows) +
            f"\n\nmean agreement over {len(ok)} cases with contact: {100 * np.mean(ok):.1f} %"
            if ok else "no case had a reference contact")
    (out / f"table1_contact_force{tag}.md").write_text(text + "\n")
    (out / f"table1_contact_force{tag}.json").write_text(json.dumps(res, indent=2))
    return text


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", default="out/paper")
    ap.add_argument("--out", default=None)
    ap.add_argument("--table1", action="store_true", help="run the nine contact-force cases first")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a scenario field of the Table I runs (repeatable), e.g. "
                         "plant.mismatch.stiffness_scale.shaft=1.0")
    ap.add_argument("--tag", default="", help="suffix of the Table I files (e.g. _calibrated)")
    a = ap.parse_args(argv)
    runs = Path(a.runs)
    out = Path(a.out or a.runs)
    out.mkdir(parents=True, exist_ok=True)
    if a.table1:
        print(table1(out, overrides=parse_sets(a.set), tag=a.tag))
    if not a.no_figures:
        figures(runs, out)
    print(summary_table(runs, out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
