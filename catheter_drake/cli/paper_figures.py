"""The paper's experiments in simulation: figures, Table I and ``summary.md`` from the run logs.

    catheter-paper-figures [--runs out/paper] [--out DIR]
    catheter-paper-figures --table1 [--set FIELD=VALUE ...] [--tag _calibrated]   # run Table I first

Reads the runs that ``catheter-paper`` (:mod:`catheter_drake.cli.paper`) writes into
``--runs`` and writes into ``--out`` (default: the same folder), each figure as PNG and PDF,
each carrying the paper's values beside ours:

* ``fig5_tracking_xz_xy``: true tip trajectories in the XZ and XY planes at 0.6, 1.2 and
  2.4 mm/s, the desired trajectory and the tube walls (paper Fig. 5);
* ``fig6_tracking_error``: true and measured error against the curvilinear abscissa of P,
  pure PD and with feed-forward, the paper's largest errors as lines (paper Fig. 6);
* ``fig7_positioning``: positioning convergence at 60 and 166 mm with the paper's ~0.2 mm
  (paper Fig. 7);
* ``fig_table1_contact_force`` and ``table1_contact_force<tag>.md`` / ``.json``: the nine
  contact-force cases (estimated = controller FE model, reference = the simulated
  mismatched robot, both averaged over the last second of each case) with the nominal and
  the identified controller model beside the paper's 97.1 % (paper Table I);
* ``fig1_coupling``: decoupled vs coupled control in the 1.2 mm/s tracking experiment
  (error and cable commands; the paper's Section III.A);
* ``summary.md``: the paper's numbers beside ours, every run's summary, what is missing.

A figure whose runs are missing is not written (its absence and the command that makes
the runs are reported); with no runs at all: one ``error:`` line, exit 2, nothing written.
Every file is written to a temporary name and renamed.
"""
from __future__ import annotations

import json
import math
import os
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from catheter_drake.cli.common import Parser, error, guard
from catheter_drake.scenario import load_scenario
from catheter_drake.systems.logger import read_log
from catheter_drake.systems.run import contact_friction_sums, true_tip_errors

__all__ = ["PAPER", "SPEEDS", "write_outputs", "fig5", "fig6", "fig7", "fig_table1", "fig1_coupling",
           "table1_rows", "summary_markdown", "main"]

# The paper's values (Zhang et al., RA-L 2019, Section V): largest tracking error per
# insertion speed (Fig. 6), mean error on straight parts, positioning bound (Fig. 7),
# contact-force agreement with a force sensor (Table I).
PAPER = {"max_error_mm": {"0p6": 2.0, "1p2": 3.2, "2p4": 4.8}, "straight_mean_error_mm": 0.3,
         "positioning_floor_mm": 0.2, "table1_agreement_pct": 97.1}
# key, label, colour (one colour per speed in every figure)
SPEEDS = (("0p6", "0.6 mm/s", "tab:blue"), ("1p2", "1.2 mm/s", "tab:orange"), ("2p4", "2.4 mm/s", "tab:green"))
POSITIONING = (("positioning_60mm", "60 mm", "tab:purple"), ("positioning_166mm", "166 mm", "tab:brown"))
TABLE1_TAGS = (("", "nominal"), ("_identified", "identified"))
CABLES = ("tab:purple", "tab:brown", "tab:pink", "tab:olive")   # not the speeds' colours
FORMATS = ("png", "pdf")
MISMATCH = ("Robot mismatched: shaft E x0.8, bending-section E x1.2, cable offsets x0.95, cable angles +0.03 rad; "
            "tracker 20 Hz, 50 ms latency, 0.3 mm RMS noise, 2 % dropped frames; K_P = 0.2, K_D = 0.002")
MAKE = "catheter-paper --out {runs} --only {what}"


@dataclass
class Outputs:
    written: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


# ------------------------------------------------------------------------------ reading
def load_run(runs: Path, name: str):
    """The samples of ``<runs>/<name>.log.jsonl``, or None when it is absent or empty."""
    p = Path(runs) / f"{name}.log.jsonl"
    if not p.exists():
        return None
    _, samples, _ = read_log(p)
    return samples or None


def _errors(name: str, samples):
    """t (s), s of P (mm), true error (mm), measured error (mm, NaN on dropped frames)."""
    sc = load_scenario(name)
    s, e = true_tip_errors(sc, samples)
    t = np.array([r["t"] for r in samples])
    meas = np.linalg.norm(np.array([r["tracking_error"] for r in samples]), axis=1)
    # no measurement on a dropped frame, nor before the robot controller's first update (zero error)
    valid = np.array([r["tip_valid"][0] > 0.5 for r in samples]) & (meas > 0)
    return t, 1e3 * s, 1e3 * e, np.where(valid, 1e3 * meas, np.nan)


def _scenario_of(run_name: str) -> str:
    return run_name[:-3] if run_name.endswith("_ff") else run_name


# ------------------------------------------------------------------------------ figures
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _caption(fig, text: str, right: float = 0.97) -> None:
    """The figure's caption below its axes (a Text artist with gid "caption"); ``right``:
    the axes' right edge (figure fraction, room for a legend beside them)."""
    wrapped = textwrap.fill(text, int(fig.get_figwidth() * 17))
    n = wrapped.count("\n") + 1
    h_in = fig.get_figheight()
    frac = (n * 0.125 + 0.25) / h_in
    fig.subplots_adjust(bottom=frac + 0.06, right=right)
    fig.text(0.01, 0.01, wrapped, fontsize=7, va="bottom", ha="left", gid="caption")


def _bends(traj):
    """[(s0, s1)] (mm) of the curved parts of a trajectory."""
    s = np.linspace(0.0, traj.length, 2001)
    k = np.asarray(traj.curvature(s)) > 1e-9
    out, start = [], None
    for si, ki in zip(s, k):
        if ki and start is None:
            start = si
        if not ki and start is not None:
            out.append((1e3 * start, 1e3 * si))
            start = None
    if start is not None:
        out.append((1e3 * start, 1e3 * s[-1]))
    return out


def fig5(runs: Path):
    """Paper Fig. 5: true tip paths in XZ and XY with the desired trajectory and the tube
    walls; None without any tracking run."""
    data = [(k, label, c, load_run(runs, f"tracking_rigid_{k}")) for k, label, c in SPEEDS]
    data = [d for d in data if d[3] is not None]
    if not data:
        return None
    plt = _plt()
    sc = load_scenario(f"tracking_rigid_{data[0][0]}")
    env = sc.load_environment()
    traj = sc.build_trajectory(env)
    fig, ax = plt.subplots(2, 1, figsize=(8, 7.5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    s = np.linspace(0.0, traj.length, 400)
    P = 1e3 * np.asarray(traj.point(s))
    tube = env.tube
    if tube is not None:
        c = tube.centreline
        sw = np.linspace(0.0, c.length, 400)
        C = 1e3 * np.asarray(c.point(sw))
        F = np.asarray(c.frames(sw))
        r = 1e3 * np.asarray(tube.radius(sw))
        # the wall's trace in the XZ plane: the in-plane normal of the (planar) centreline
        n = F[:, :, 2].copy()
        n[:, 1] = 0.0
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        for sign, lab in ((1, "tube walls (28 mm)"), (-1, None)):
            W = C + sign * r[:, None] * n
            ax[0].plot(W[:, 0], W[:, 2], color="0.35", lw=1.5, label=lab)
    ax[0].plot(P[:, 0], P[:, 2], "k--", lw=1, label="desired trajectory (centreline)")
    ymax = 1.0
    for k, label, colour, smp in data:
        tip = 1e3 * np.array([x["sim_tip_position"] for x in smp])
        ax[0].plot(tip[:, 0], tip[:, 2], color=colour, lw=1.2, label=f"tip, {label}")
        ax[1].plot(tip[:, 0], tip[:, 1], color=colour, lw=1.2, label=f"tip, {label}")
        ymax = max(ymax, 1.2 * float(np.max(np.abs(tip[:, 1]))))
    ax[1].plot(P[:, 0], P[:, 1], "k--", lw=1, label="desired trajectory")
    ax[0].set_ylabel("Z (mm)")
    ax[0].set_aspect("equal", adjustable="datalim")
    ax[0].set_title("Trajectory in the XZ plane")
    ax[1].set_title(f"Trajectory in the XY plane (tube walls at Y = ±{r[0]:.0f} mm, off this scale)"
                    if tube is not None else "Trajectory in the XY plane")
    ax[1].set_ylim(-ymax, ymax)
    ax[1].set_ylabel("Y (mm)")
    ax[1].set_xlabel("X (mm)")
    ax[0].legend(fontsize=7, loc="lower left")
    ax[1].legend(fontsize=7, loc="lower left", ncol=4)
    fig.suptitle("Fig. 5: tip trajectories through the rigid S-tube (simulated robot)")
    _caption(fig, "True tip of the simulated robot (no tracker noise) at the paper's three insertion speeds "
                  "against the desired trajectory, the tube's centreline; the walls are the tube's inner "
                  f"surface (the tip's centre stays 3.5 mm inside them). {MISMATCH}. Paper Fig. 5 shows the same "
                  "two views of its real robot's tip (tracked by an Aurora).")
    return fig


def fig6(runs: Path):
    """Paper Fig. 6: error against the curvilinear abscissa of P, true and measured, PD
    and PD + feed-forward, the paper's largest errors as lines; None without tracking runs."""
    panels = []
    for suffix, title in (("", "paper's PD (K_P = 0.2, K_D = 0.002)"),
                          ("_ff", "PD + feed-forward of the FE model's cable displacement")):
        runs_p = [(k, label, c, load_run(runs, f"tracking_rigid_{k}{suffix}")) for k, label, c in SPEEDS]
        if any(r[3] is not None for r in runs_p):
            panels.append((suffix, title, runs_p))
    if not panels:
        return None
    plt = _plt()
    sc = load_scenario("tracking_rigid_1p2")
    traj = sc.build_trajectory(sc.load_environment())
    fig, axes = plt.subplots(len(panels), 1, figsize=(12, 3.6 * len(panels) + 2.0), sharex=True, squeeze=False)
    for ax, (suffix, title, runs_p) in zip(axes[:, 0], panels):
        for i, (b0, b1) in enumerate(_bends(traj)):
            ax.axvspan(b0, b1, color="0.9", zorder=0, label="bends of the trajectory" if i == 0 else None)
        for k, label, colour, smp in runs_p:
            if smp is None:
                continue
            _, s, e_true, e_meas = _errors(f"tracking_rigid_{k}", smp)
            ax.plot(s, e_meas, color=colour, lw=0.6, alpha=0.3, label=f"measured (tracker), {label}")
            ax.plot(s, e_true, color=colour, lw=1.3, label=f"true, {label}")
        for k, label, colour in SPEEDS:
            ax.axhline(PAPER["max_error_mm"][k], color=colour, ls="--", lw=1.2,
                       label=f"paper's largest error, {label}: {PAPER['max_error_mm'][k]:g} mm")
        ax.axhline(PAPER["straight_mean_error_mm"], color="k", ls=":", lw=1,
                   label=f"paper's mean on straight parts: ~{PAPER['straight_mean_error_mm']:g} mm")
        ax.set_ylim(0, 5.2)
        ax.set_xlim(0, 1e3 * traj.length)
        ax.set_ylabel("bending-plane error (mm)")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    axes[-1, 0].set_xlabel("curvilinear abscissa s of P along the desired trajectory (mm)")
    fig.suptitle("Fig. 6: tracking error through the rigid S-tube")
    _caption(fig, "x: the arc length s of P, the trajectory point nearest the true tip (the paper plots its "
                  "Fig. 6 along the path as well); the tip starts at s = 5 mm and the insertion stops with it "
                  "4.5 mm before the end. Solid, true error: bending-plane distance of the simulated robot's "
                  "true tip to P (the paper's definition). Faint, measured error: what the controller sees "
                  "through the simulated tracker. Dashed: the paper's largest errors (2 / 3.2 / 4.8 mm); "
                  "dotted: its ~0.3 mm mean on straight parts. Square wave on the first straight part "
                  "(s < 20 mm, t < 13 s at 1.2 mm/s): the true error steps between 0 and 0.10 mm because "
                  "one 10 um cable step of the simulated stepper drives (plant.drives.cable_step) moves the "
                  "straight catheter's tip by 0.0975 mm, and the PD, fed with the 0.3 mm RMS tracker noise, "
                  "toggles single steps; with 0.1 um steps the error is continuous with the same mean "
                  f"(0.071 vs 0.070 mm at 1.2 mm/s, 1 s < t < 12 s). It is the drives' resolution, not an "
                  f"artefact. {MISMATCH}.", right=0.74)
    return fig


def fig7(runs: Path):
    """Paper Fig. 7: positioning error over time with the paper's ~0.2 mm; None without runs."""
    data = [(n, label, c, load_run(runs, n)) for n, label, c in POSITIONING]
    data = [d for d in data if d[3] is not None]
    if not data:
        return None
    plt = _plt()
    fig, ax = plt.subplots(1, 1, figsize=(8, 5.2))
    for name, label, colour, smp in data:
        sc = load_scenario(name)
        t, _, e_true, e_meas = _errors(name, smp)
        k = t >= sc.robot_loop.start_time
        if not np.any(k):
            continue
        ax.plot(t[k] - sc.robot_loop.start_time, e_meas[k], color=colour, lw=0.6, alpha=0.35,
                label=f"measured (tracker), catheter length {label}")
        ax.plot(t[k] - sc.robot_loop.start_time, e_true[k], color=colour, lw=1.4,
                label=f"true, catheter length {label}")
    ax.axhline(PAPER["positioning_floor_mm"], color="k", ls="--", lw=1.2,
               label=f"paper: converges to ~{PAPER['positioning_floor_mm']:g} mm (both lengths)")
    ax.set_yscale("log")
    ax.set_xlabel("time since the robot controller started (s)")
    ax.set_ylabel("bending-plane error (mm)")
    ax.legend(fontsize=7)
    fig.suptitle("Fig. 7: positioning at a fixed point")
    _caption(fig, "Catheter length = the tip's arc length beyond the tube entrance. The robot controller is "
                  "off while the catheter is inserted at 10 mm/s (the tip rests where the wall pushes it) and "
                  "starts when the insertion stops (t = 0 here). Solid: true error of the simulated robot's "
                  "tip (its steps are the drives' 10 um cable steps, as in Fig. 6); faint: measured through "
                  "the simulated tracker, which levels off at its noise (0.3 mm "
                  "RMS in 3D: per-axis sigma 0.17 mm, a mean of 0.22 mm in the bending plane), close to the "
                  f"paper's ~0.2 mm (dashed; the paper measures with its tracker). {MISMATCH}.")
    return fig


def table1_rows(runs: Path, tag: str = ""):
    """The Table I rows of the runs ``<runs>/table1/contact_force<tag>_<case>``: a list of
    dicts (case, insertion_mm, target_z_mm, reference_N, estimated_N, agreement,
    final_error_mm) in the scenario's case order, or None when any case is missing."""
    base = load_scenario("contact_force_rod")
    rows = []
    for case in base.contact_cases:
        name = f"contact_force{tag}_{case.name}"
        smp = load_run(Path(runs) / "table1", name)
        summ = Path(runs) / "table1" / f"{name}.summary.json"
        if smp is None or not summ.exists():
            return None
        t = np.array([x["t"] for x in smp])
        last = t >= t[-1] - 1.0
        est = float(np.mean([sum(x["contact_forces"]["magnitudes"]) for x, k in zip(smp, last) if k]))
        ref = float(np.mean([sum(x["sim_contact_forces"]["magnitudes"]) for x, k in zip(smp, last) if k]))
        agree = 1.0 - abs(est - ref) / ref if ref > 0 else float("nan")
        sj = json.loads(summ.read_text())
        if "final_error_mm" not in sj.get("true", {}):
            return None                      # an older run: re-run it
        rows.append(dict(case=case.name, insertion_mm=1e3 * case.insertion, target_z_mm=1e3 * case.target_z,
                         reference_N=ref, estimated_N=est, agreement=agree,
                         final_error_mm=sj["true"]["final_error_mm"], sim_time_s=sj.get("sim_time_s", base.duration)))
    return rows


def _mean_agreement(rows) -> float:
    ok = [r["agreement"] for r in rows if math.isfinite(r["agreement"])]
    return 100.0 * float(np.mean(ok)) if ok else float("nan")


def _model_caption(runs: Path, tag: str) -> str:
    if tag == "":
        return ("controller model: nominal (models/catheters/paper_catheter.yaml), i.e. not the robot it "
                "controls (r" + MISMATCH.split(";")[0][1:] + ")")
    if tag == "_identified":
        rep = Path(runs) / "paper_catheter_identified.json"
        scales = ""
        if rep.exists():
            r = json.loads(rep.read_text())
            scales = ", ".join(f"{k} x{v:.3f}" for k, v in r.get("scales", {}).items())
            scales = f" ({scales})"
        return ("controller model: identified by catheter-identify-stiffness from tracker-measured tip "
                f"deflections of the robot{scales}; the robot keeps its full mismatch")
    return f"controller model and robot as set for the runs tagged {tag!r}"


def table1_markdown(runs: Path, rows, tag: str) -> str:
    full = load_scenario("contact_force_rod").duration
    short = min(r["sim_time_s"] for r in rows)
    head = (f"Table I ({_model_caption(runs, tag)}): mean agreement **{_mean_agreement(rows):.1f} %** over "
            f"{sum(math.isfinite(r['agreement']) for r in rows)} cases with contact; paper: "
            f"{PAPER['table1_agreement_pct']:g} % (FE estimate vs force sensor)."
            + (f" Short runs: {short:g} of {full:g} s, not converged." if short < full - 1e-6 else "") + "\n\n")
    lines = ["| case | insertion (mm) | target z (mm) | reference (sim. robot) mN | estimated (FE) mN | agreement | "
             "final tip error (mm) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['insertion_mm']:.0f} | {r['target_z_mm']:.0f} | "
                     f"{1e3 * r['reference_N']:.1f} | "
                     f"{1e3 * r['estimated_N']:.1f} | {100 * r['agreement']:.1f} % | {r['final_error_mm']:.2f} |")
    return head + "\n".join(lines) + "\n"


def fig_table1(runs: Path):
    """Paper Table I as bars: reference vs the estimates of the nominal and the identified
    controller model, the paper's 97.1 % beside our mean agreements; None without runs."""
    sets = [(tag, what, table1_rows(runs, tag)) for tag, what in TABLE1_TAGS]
    sets = [s for s in sets if s[2] is not None]
    if not sets:
        return None
    plt = _plt()
    fig, ax = plt.subplots(1, 1, figsize=(9, 5.5))
    cases = [r["case"] for r in sets[0][2]]
    x = np.arange(len(cases))
    w = 0.8 / (len(sets) + 1)
    ax.bar(x - 0.4 + w / 2, [1e3 * r["reference_N"] for r in sets[0][2]], w, color="0.4",
           label="reference: simulated robot's contact force (the paper: force sensor)")
    for i, ((tag, what, rows), colour) in enumerate(zip(sets, ("tab:red", "tab:blue"))):
        ax.bar(x - 0.4 + w * (i + 1.5), [1e3 * r["estimated_N"] for r in rows], w, color=colour,
               label=f"estimated by the {what} controller FE model: mean agreement {_mean_agreement(rows):.1f} %")
    ax.plot([], [], " ",
            label=f"paper, Table I: {PAPER['table1_agreement_pct']:g} % agreement (FE estimate vs force sensor)")
    ax.set_xticks(x, cases)
    ax.set_xlabel("case (A: contact location on the bending section, B: tip target)")
    ax.set_ylabel("contact force (mN)")
    ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("Table I: contact-force estimation, single contact on a rod post")
    _caption(fig, "Agreement = 1 - |estimated - reference| / reference per case, averaged over the nine cases; "
                  "forces are the total normal contact force averaged over the last second of each closed-loop "
                  "run. " + "; ".join(f"{what.capitalize()}: {_model_caption(runs, tag)}" for tag, what, _ in sets)
             + ". Paper: 97.1 % (real robot, force sensor).")
    return fig


def fig1_coupling(runs: Path):
    """Decoupled vs coupled control at 1.2 mm/s (the paper's Section III.A); None unless both runs exist."""
    runs_c = [(n, label, load_run(runs, n)) for n, label in
              (("tracking_rigid_1p2", "decoupled (paper)"), ("coupled_tracking_rigid_1p2", "coupled"))]
    if any(r[2] is None for r in runs_c):
        return None
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(9, 7.5), sharex=True)
    for (name, label, smp), ls in zip(runs_c, ("-", "--")):
        t, _, e, _ = _errors(name, smp)
        ax[0].plot(t, e, ls, lw=1.1, color="tab:orange" if ls == "-" else "k", label=f"true error, {label}")
        cmd = 1e3 * np.array([r["cable_displacement"] for r in smp])
        for i in range(cmd.shape[1]):
            ax[1].plot(t, cmd[:, i], ls, lw=1, color=CABLES[i % len(CABLES)], label=f"{label}, cable {i + 1}")
    ax[0].axhline(PAPER["max_error_mm"]["1p2"], color="tab:orange", ls=":", lw=1,
                  label="paper's largest error at 1.2 mm/s (decoupled): 3.2 mm")
    ax[0].set_ylabel("bending-plane error (mm)")
    ax[0].legend(fontsize=7)
    ax[1].set_ylabel("cable command (mm)")
    ax[1].set_xlabel("time (s)")
    ax[1].legend(fontsize=6, ncol=2)
    fig.suptitle("Decoupled vs coupled control, rigid S-tube at 1.2 mm/s (paper Section III.A)")
    _caption(fig, "The paper argues (Section III.A, Fig. 1) that coupling insertion and bending makes the "
                  "control fail through contacts; it reports no coupled run. Coupled here: the 3D error with "
                  "the unprojected 3 x 4 Jacobian, whose pseudo-inverse also asks for zero motion along the "
                  "trajectory, which only co-contraction gives; the co-contraction integrates until a cable "
                  f"saturates and the tip falls onto the wall. {MISMATCH}.")
    return fig


FRICTION_RUNS = (("tracking_rigid_1p2", "frictionless robot", "k", "-"),
                 ("tracking_rigid_1p2_friction_mu0p1", "wall mu 0.1, frictionless model (a)", "tab:blue", "-"),
                 ("tracking_rigid_1p2_friction_mu0p1_model", "wall mu 0.1, model with it (b)", "tab:blue", "--"),
                 ("tracking_rigid_1p2_friction_mu0p3", "wall mu 0.3, frictionless model (a)", "tab:red", "-"),
                 ("tracking_rigid_1p2_friction_mu0p3_model", "wall mu 0.3, model with it (b)", "tab:red", "--"))


def fig_friction(runs: Path):
    """Tracking at 1.2 mm/s with wall friction mu 0.1 / 0.3 and cable friction mu_c 0.1 in
    the simulated robot, the controller's model (a) frictionless or (b) with the wall
    friction: true error along the path, and the friction forces, the robot's against the
    (b) model's estimate; None unless the frictionless run and a friction run exist."""
    loaded = [(n, label, c, ls, load_run(runs, n)) for n, label, c, ls in FRICTION_RUNS]
    if loaded[0][4] is None or all(r[4] is None for r in loaded[1:]):
        return None
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(12, 8.5))
    for n, label, colour, ls, smp in loaded:
        if smp is None:
            continue
        t, s_p, e, _ = _errors(n.removesuffix("_model"), smp)
        ax[0].plot(s_p, e, ls, color=colour, lw=1.0, label=f"true error, {label}")
        if n == "tracking_rigid_1p2":
            continue
        keep = t >= 80.0
        model = n.endswith("_model")
        mN = 1e3 * contact_friction_sums(smp, "contact_forces" if model else "sim_contact_forces")
        ax[1].plot(t[keep], mN[keep], "--" if model else "-", color=colour, lw=1.0 if model else 1.4,
                   label=(f"estimate of the model with friction (b), {label.split(',')[0]}" if model
                          else f"simulated robot, {label.split(',')[0]}"))
    ax[0].axhline(PAPER["max_error_mm"]["1p2"], color="tab:orange", ls=":", lw=1,
                  label="paper's largest error at 1.2 mm/s (frictionless): 3.2 mm")
    ax[0].set_xlabel("curvilinear abscissa s of P along the desired trajectory (mm)")
    ax[0].set_ylabel("bending-plane error (mm)")
    ax[0].set_ylim(0, 3.4)
    ax[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax[1].set_xlabel("time (s)")
    ax[1].set_ylabel("friction forces, summed over contacts (mN)")
    ax[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.suptitle("Wall and tendon-sheath friction in the simulated robot, tracking at 1.2 mm/s (beyond the paper)")
    _caption(fig, "The robot rubs on the S-tube's wall (Coulomb mu 0.1 or 0.3) and its tendons in their "
                  "lumens (capstan mu_c 0.1); the paper's controller runs on (a) its frictionless FE model or "
                  "(b) the model with the same wall friction (fe_loop.friction). The catheter touches the wall "
                  "only in the second bend (t > 85 s). Top: the true error, frictionless robot in black. "
                  "Bottom: the robot's friction forces (solid) and the (b) model's estimate of them (dashed); "
                  "the frictionless model (a) estimates none. The mismatched model meets the wall earlier "
                  "and pressed harder than the robot, so its estimate leads and exceeds the robot's; once the "
                  "insertion stops (t = 106 s) the PD's small corrections make the robot's contacts stick "
                  f"and slip in turn. {MISMATCH}.", right=0.74)
    return fig


# ------------------------------------------------------------------------------ summary
def _mm(v) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.2f}"


def _current(s: dict) -> bool:
    """A summary in the current format (units in the keys; older runs had ``max`` in m)."""
    return "max_error_mm" in s.get("true", {}) and "sim_time_s" in s


def _summ(runs: Path, name: str, sub: str = ""):
    """A run's summary, or None when absent or in an older format (re-run it)."""
    p = Path(runs) / sub / f"{name}.summary.json"
    if not p.exists():
        return None
    s = json.loads(p.read_text())
    return s if _current(s) else None


def _short(s, scenario: str) -> str:
    full = load_scenario(scenario).duration
    return "" if s["sim_time_s"] >= full - 1e-6 else f" (short: {s['sim_time_s']:g} of {full:g} s)"


def summary_markdown(runs: Path, written: list[Path], missing: list[str]) -> str:
    """``summary.md``: the paper's figures beside ours, every run's summary, what is missing."""
    L = ["# Paper reproduction: Zhang et al., RA-L 2019, in simulation", "",
         f"Runs in `{runs}`; errors in mm (summary keys `*_error_mm`); {MISMATCH}.", "",
         "## Tracking through the rigid S-tube (paper Figs. 5-6)", "",
         "| speed | paper: largest error | ours, PD: true max / mean / straight mean / final | measured max | "
         "ours + feed-forward: true max / mean / straight mean |", "|---|---|---|---|---|"]
    for k, label, _ in SPEEDS:
        s, f = _summ(runs, f"tracking_rigid_{k}"), _summ(runs, f"tracking_rigid_{k}_ff")
        pd = ("not run" if s is None else " / ".join(_mm(s["true"][x]) for x in
              ("max_error_mm", "mean_error_mm", "straight_mean_error_mm", "final_error_mm"))
              + _short(s, f"tracking_rigid_{k}"))
        ff = ("not run" if f is None else " / ".join(_mm(f["true"][x]) for x in
              ("max_error_mm", "mean_error_mm", "straight_mean_error_mm")) + _short(f, f"tracking_rigid_{k}"))
        L.append(f"| {label} | {PAPER['max_error_mm'][k]:g} mm | {pd} | "
                 f"{'-' if s is None else _mm(s['measured']['max_error_mm'])} | {ff} |")
    L += ["", f"Paper: ~{PAPER['straight_mean_error_mm']:g} mm mean on straight parts.", "",
          "## Positioning (paper Fig. 7)", "",
          "| catheter length | paper | initial true error | final true error | final measured error |",
          "|---|---|---|---|---|"]
    for name, label, _ in POSITIONING:
        s = _summ(runs, name)
        if s is None:
            L.append(f"| {label} | ~{PAPER['positioning_floor_mm']:g} mm | not run | | |")
            continue
        smp = load_run(runs, name)
        t, _, e, _ = _errors(name, smp)
        k = t >= load_scenario(name).robot_loop.start_time
        e0 = float(e[k][0]) if np.any(k) else float("nan")
        L.append(f"| {label} | ~{PAPER['positioning_floor_mm']:g} mm | {_mm(e0)} | {s['true']['final_error_mm']:.3f} | "
                 f"{s['measured']['final_error_mm']:.3f}{_short(s, name)} |")
    L += ["", "## Contact-force estimation (paper Table I)", "",
          "| controller model | mean agreement | paper |", "|---|---|---|"]
    for tag, what in TABLE1_TAGS:
        rows = table1_rows(runs, tag)
        short = "" if rows is None or min(r["sim_time_s"] for r in rows) >= load_scenario(
            "contact_force_rod").duration - 1e-6 else " (short runs)"
        L.append(f"| {what} | {'not run' if rows is None else f'{_mean_agreement(rows):.1f} %'}{short} | "
                 f"{PAPER['table1_agreement_pct']:g} % |")
    for tag, _ in TABLE1_TAGS:
        rows = table1_rows(runs, tag)
        if rows is not None:
            L += ["", table1_markdown(runs, rows, tag)]
    d, c = _summ(runs, "tracking_rigid_1p2"), _summ(runs, "coupled_tracking_rigid_1p2")
    L += ["", "## Decoupled vs coupled control at 1.2 mm/s (paper Section III.A)", "",
          f"true max error: decoupled {'not run' if d is None else _mm(d['true']['max_error_mm'])} mm, "
          f"coupled {'not run' if c is None else _mm(c['true']['max_error_mm'])} mm "
          "(the paper reports no coupled run; it argues coupling fails through contacts).", "",
          "## Every run", "",
          "| run | true max | true mean | true straight mean | true final | measured max | measured final | "
          "samples | dropped frames | FE failures | plant failures | simulated s | real-time factor |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in sorted(Path(runs).glob("*.summary.json")):
        s = json.loads(p.read_text())
        if not _current(s):
            L.append(f"| {p.name.removesuffix('.summary.json')} | older summary format: re-run it |")
            continue
        tr, me = s["true"], s["measured"]
        L.append(f"| {s['scenario']} | {_mm(tr['max_error_mm'])} | {_mm(tr['mean_error_mm'])} | "
                 f"{_mm(tr['straight_mean_error_mm'])} | {tr['final_error_mm']:.3f} | {_mm(me['max_error_mm'])} | "
                 f"{_mm(me['final_error_mm'])} | {s['samples']} | {s['dropped_frames']} | {s['fe_failures']} | "
                 f"{s['plant_failures']} | {s['sim_time_s']:g} | {s['realtime_factor']:.2f} |")
    L += ["", "## Friction in the simulated robot, 1.2 mm/s (beyond the paper)", "",
          "| run | true max / mean / RMS | robot's wall friction, final / largest (mN) |", "|---|---|---|"]
    for n, label, _, _ in FRICTION_RUNS:
        s = _summ(runs, n)
        if s is None:
            L.append(f"| {n} ({label}) | not run | |")
            continue
        fr = ("-" if "contact_friction_reference_final_N" not in s else
              f"{1e3 * s['contact_friction_reference_final_N']:.1f} / {1e3 * s['contact_friction_reference_max_N']:.1f}")
        L.append(f"| {n} ({label}) | " + " / ".join(_mm(s["true"].get(x, float("nan"))) for x in
                 ("max_error_mm", "mean_error_mm", "rms_error_mm")) + f"{_short(s, n.removesuffix('_model'))} | {fr} |")
    L += ["", "## Files", ""] + [f"- `{p.name}`" for p in written]
    if missing:
        L += ["", "Not written (runs missing):", ""] + [f"- {m}" for m in missing]
    return "\n".join(L) + "\n"


# ------------------------------------------------------------------------------ writing
def _write_text(path: Path, text: str) -> Path:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def _save(fig, out: Path, stem: str) -> list[Path]:
    paths = []
    for fmt in FORMATS:
        p = out / f"{stem}.{fmt}"
        tmp = out / f".{stem}.{fmt}.tmp"
        fig.savefig(tmp, format=fmt, dpi=130)
        os.replace(tmp, p)
        paths.append(p)
    _plt().close(fig)
    return paths


FIGURES = (("fig5_tracking_xz_xy", fig5, "tracking"), ("fig6_tracking_error", fig6, "tracking,feedforward"),
           ("fig7_positioning", fig7, "positioning"), ("fig_table1_contact_force", fig_table1,
                                                       "table1,table1_identified"),
           ("fig1_coupling", fig1_coupling, "tracking_rigid_1p2,coupling"),
           ("fig_friction_tracking", fig_friction, "tracking_rigid_1p2,friction"))


def has_runs(runs: Path) -> bool:
    runs = Path(runs)
    return runs.is_dir() and (any(runs.glob("*.log.jsonl")) or any((runs / "table1").glob("*.log.jsonl")))


def write_outputs(runs: Path, out: Path) -> Outputs:
    """Every figure whose runs exist, the Table I files and ``summary.md`` (see module doc)."""
    runs, out = Path(runs), Path(out)
    res = Outputs()
    out.mkdir(parents=True, exist_ok=True)
    missing = []
    for stem, make, what in FIGURES:
        fig = make(runs)
        if fig is None:
            missing.append(f"{stem}: make its runs with `{MAKE.format(runs=runs, what=what)}`")
            continue
        res.written += _save(fig, out, stem)
    for tag, _ in TABLE1_TAGS:
        rows = table1_rows(runs, tag)
        if rows is not None:
            res.written.append(_write_text(out / f"table1_contact_force{tag}.md", table1_markdown(runs, rows, tag)))
            res.written.append(_write_text(out / f"table1_contact_force{tag}.json", json.dumps(rows, indent=2)))
    summary = out / "summary.md"
    _write_text(summary, summary_markdown(runs, res.written + [summary], missing))
    res.written.append(summary)
    res.notes = [f"note: not written, {m}" for m in missing]
    return res


@guard
def main(argv=None) -> int:
    ap = Parser(prog="catheter-paper-figures", description=__doc__)
    ap.add_argument("--runs", default="out/paper", help="folder of the runs (catheter-paper --out)")
    ap.add_argument("--out", default=None, help="where the figures go (default: --runs)")
    ap.add_argument("--table1", action="store_true", help="run the nine Table I cases first (with --set, --tag)")
    ap.add_argument("--no-figures", action="store_true", help="with --table1: only the Table I files")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a scenario field of the Table I runs (repeatable), e.g. "
                         "plant.mismatch.stiffness_scale.shaft=1.0")
    ap.add_argument("--tag", default="", help="suffix of the Table I runs and files (e.g. _calibrated)")
    a = ap.parse_args(argv)
    runs = Path(a.runs)
    out = Path(a.out or a.runs)
    if a.table1:
        from catheter_drake.cli.paper_runs import run_experiments, table1_plan
        from catheter_drake.cli.run_scenario import parse_sets
        if a.tag and (os.sep in a.tag or a.tag in (".", "..")):
            return error(f"--tag must be a plain suffix, got {a.tag!r}")
        try:
            exps = table1_plan(runs, parse_sets(a.set), a.tag)
        except Exception as e:  # noqa: BLE001 - a bad --set is a user error (ConfigError and YAML errors)
            return error(f"--set: {e}")
        runs.mkdir(parents=True, exist_ok=True)
        rep = run_experiments(exps, runs)
        if rep.interrupted:
            print(f"interrupted during {rep.interrupted}; finished cases are kept in {runs / 'table1'}",
                  file=sys.stderr)
            return 130
        if rep.failed:
            for name, why in rep.failed.items():
                print(f"failed: {name}: {why}", file=sys.stderr)
            return 1
        rows = table1_rows(runs, a.tag)
        out.mkdir(parents=True, exist_ok=True)
        text = table1_markdown(runs, rows, a.tag)
        _write_text(out / f"table1_contact_force{a.tag}.md", text)
        _write_text(out / f"table1_contact_force{a.tag}.json", json.dumps(rows, indent=2))
        print(text)
        if a.no_figures:
            return 0
    if not has_runs(runs):
        return error(f"no runs in {runs} (expected e.g. {runs / 'tracking_rigid_1p2.log.jsonl'}); make them with "
                      f"`catheter-paper --out {runs}` (all, ~15-20 min of CPU) or a part of them, e.g. "
                      f"`catheter-paper --out {runs} --only tracking`")
    res = write_outputs(runs, out)
    for line in res.notes:
        print(line, file=sys.stderr)
    print(f"wrote {len(res.written)} file(s) to {out}: {', '.join(p.name for p in res.written)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
