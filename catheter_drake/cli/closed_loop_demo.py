"""The paper's tracking experiment at 1.2 mm/s in closed loop, with Meshcat live.

    catheter-closed-loop [--headless] [--scenario tracking_rigid_1p2] [--out out]
                         [--duration S] [--realtime R]

Starts Drake's Meshcat on localhost (prints its URL; opens a browser unless --headless),
runs the scenario (simulated mismatched robot, tracker noise and dropped frames, K_P =
0.2, K_D = 0.002, tracker at 20 Hz) with a progress bar, and exits by itself at the end
of the run after writing to ``--out``: the crash-safe run log, the summary, the
self-contained HTML replay (``<name>.html``) and the figures (tip trajectory XZ/XY and
error over time, ``<name>_tracking.png``).
"""
from __future__ import annotations

import argparse
import sys
import webbrowser
from pathlib import Path

import numpy as np


def plot_run(scenario, samples, png: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from catheter_drake.control.projection import Projection
    traj = scenario.build_trajectory(scenario.load_environment())
    proj = Projection(traj, scenario.trajectory.window)
    t = np.array([r["t"] for r in samples])
    tip = np.array([r["sim_tip_position"] for r in samples])
    s_hint, e = None, []
    for x in tip:
        pf = proj.project(x, s_hint)
        s_hint = pf.s
        e.append(np.linalg.norm(pf.error_2d))
    P = np.asarray(traj.point(np.linspace(0, traj.length, 300)))
    fig, ax = plt.subplots(3, 1, figsize=(7, 8))
    ax[0].plot(1e3 * P[:, 0], 1e3 * P[:, 2], "k--", lw=1, label="desired")
    ax[0].plot(1e3 * tip[:, 0], 1e3 * tip[:, 2], lw=1, label="tip")
    ax[0].set_xlabel("X (mm)"); ax[0].set_ylabel("Z (mm)"); ax[0].legend(fontsize=8)
    ax[1].plot(1e3 * P[:, 0], 1e3 * P[:, 1], "k--", lw=1)
    ax[1].plot(1e3 * tip[:, 0], 1e3 * tip[:, 1], lw=1)
    ax[1].set_xlabel("X (mm)"); ax[1].set_ylabel("Y (mm)")
    ax[2].plot(t, 1e3 * np.array(e), lw=1)
    ax[2].set_xlabel("time (s)"); ax[2].set_ylabel("bending-plane error (mm)")
    ax[0].set_title(f"{scenario.name}: closed loop, simulated robot")
    fig.tight_layout(); fig.savefig(png, dpi=120); plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--headless", action="store_true", help="do not open a browser")
    ap.add_argument("--scenario", default="tracking_rigid_1p2")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    ap.add_argument("--realtime", type=float, default=0.0, help="pace to this real-time rate (0 = as fast as possible)")
    a = ap.parse_args(argv)
    from pydrake.geometry import Meshcat, MeshcatParams

    from catheter_drake.scenario import load_scenario
    from catheter_drake.systems.logger import read_log
    from catheter_drake.systems.run import run_scenario
    from catheter_drake.yamlio import ConfigError
    from catheter_drake.cli.run_scenario import format_summary
    try:
        sc = load_scenario(a.scenario)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    meshcat = Meshcat(MeshcatParams(host="localhost"))
    print(f"Meshcat live at {meshcat.web_url()}", flush=True)
    if not a.headless:
        webbrowser.open(meshcat.web_url())
    r = run_scenario(sc, a.out, meshcat=meshcat, realtime_rate=a.realtime, duration=a.duration)
    _, samples, _ = read_log(r.log_path)
    png = Path(a.out) / f"{sc.name}_tracking.png"
    plot_run(sc, samples, png)
    print(format_summary(r.summary))
    print(f"figure: {png}\nreplay: {r.html_path}\nlog: {r.log_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
