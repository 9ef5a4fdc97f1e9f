"""The paper's tracking experiment at 1.2 mm/s in closed loop, with Meshcat live.

    catheter-closed-loop [--headless] [--scenario tracking_rigid_1p2] [--out out]
                         [--duration S] [--realtime R] [--keep-open]

Starts Drake's Meshcat on localhost (prints its URL once, with the scenario; opens a
browser unless --headless, and says so when the machine has no display to open one on),
runs the scenario (simulated mismatched robot, tracker noise and dropped frames, K_P =
0.2, K_D = 0.002, tracker at 20 Hz) with a progress bar, and exits by itself at the end
of the run after writing to ``--out``: the crash-safe run log, the summary, the
self-contained HTML replay (``<name>.html``) and the figures (tip trajectory XZ/XY and
error over time, ``<name>_tracking.png``). ``--keep-open`` keeps Meshcat serving after the
run until Enter. Ctrl-C stops the run cleanly and keeps what ran (exit status 130).
"""
from __future__ import annotations

import signal
import sys
from pathlib import Path

import numpy as np

from catheter_drake.files import atomic_path
from catheter_drake.cli.common import (EXIT_INTERRUPTED, Parser, guard, number, start_meshcat,
                                       wait_for_enter)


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
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


@guard
def main(argv=None) -> int:
    ap = Parser(prog="catheter-closed-loop", description=__doc__)
    ap.add_argument("--headless", action="store_true", help="do not open a browser")
    ap.add_argument("--scenario", default="tracking_rigid_1p2")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=number(0, lo_open=True, unit="s"),
                    help="simulated seconds (default: the scenario's)")
    ap.add_argument("--realtime", type=number(0, unit="(0 = as fast as possible)"), default=0.0,
                    help="pace to this real-time rate (0 = as fast as possible)")
    ap.add_argument("--keep-open", action="store_true", help="keep Meshcat serving after the run until Enter")
    a = ap.parse_args(argv)
    from catheter_drake.cli.run_scenario import format_summary
    from catheter_drake.scenario import load_scenario
    from catheter_drake.systems.logger import read_log
    from catheter_drake.systems.run import RunInterrupted, run_scenario
    sc = load_scenario(a.scenario)
    T = sc.duration if a.duration is None else a.duration
    meshcat = start_meshcat(f"{sc.name} ({T:g} s simulated)", not a.headless, a.realtime, a.keep_open)
    code = 0
    try:
        r = run_scenario(sc, a.out, meshcat=meshcat, realtime_rate=a.realtime, duration=T)
    except RunInterrupted as stop:
        r, code = stop.output, EXIT_INTERRUPTED
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # asked to stop: a further Ctrl-C must not break the exit
        print(f"interrupted at t = {r.sim_time_s:.2f} s of {T:g} s; the log and the summary hold what ran",
              file=sys.stderr)
    _, samples, _ = read_log(r.log_path)
    print(format_summary(r.summary))
    if samples:
        png = Path(a.out) / f"{sc.name}_tracking.png"
        plot_run(sc, samples, png)
        print(f"figure: {png}")
    print(f"replay: {r.html_path}\nlog: {r.log_path}")
    if a.keep_open and code == 0:
        wait_for_enter(meshcat)
    return code


if __name__ == "__main__":
    sys.exit(main())
