"""A study's report from its table: ``summary.md`` and plots (PNG, matplotlib without pyplot).

* ``plot_<parameter>.png``: each output against that swept parameter, one panel per
  output: a box per value with the medians joined for a grid/values axis, a scatter with
  the binned median (deciles of the parameter) for a drawn one.
* ``heatmap_<output>.png``: with exactly two grid/values axes, the median of each output
  over the two (the other parameters, if any, pooled).

Only cases with status ``done`` enter statistics and plots; timing outputs are left out
of the plots (:func:`.outputs.is_timing`). Values are shown in the outputs' own units.
"""
from __future__ import annotations

import io
import math
import re
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .outputs import is_timing
from .results import META_COLUMNS, TAIL_COLUMNS, read_table, write_atomic
from .spec import StudySpec

__all__ = ["write_report"]

MAX_ROWS = 200      # rows of the per-grid-point table in summary.md


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")


def _numeric(values) -> bool:
    return all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in values)


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def _save(fig: Figure, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_atomic(path, buf.getvalue())


def _plot_parameter(key: str, random: bool, x: list, cols: dict[str, list], path: Path) -> None:
    n = len(cols)
    nc = min(n, 3)
    nr = -(-n // nc)
    fig = Figure(figsize=(4.2 * nc, 3.2 * nr), layout="constrained")
    panels = fig.subplots(nr, nc, squeeze=False).ravel()
    for ax in panels[n:]:
        ax.set_visible(False)
    for ax, (name, y) in zip(panels, cols.items()):
        y = np.array([np.nan if v is None else v for v in y], float)
        if random:
            xv = np.array(x, float)
            ax.scatter(xv, y, s=10, alpha=0.6, label="case")
            edges = np.unique(np.quantile(xv, np.linspace(0, 1, 11)))
            if len(edges) > 2:
                idx = np.clip(np.searchsorted(edges, xv, side="right") - 1, 0, len(edges) - 2)
                mids, meds = [], []
                for b in range(len(edges) - 1):
                    sel = (idx == b) & np.isfinite(y)
                    if np.any(sel):
                        mids.append(np.median(xv[sel]))
                        meds.append(np.median(y[sel]))
                ax.plot(mids, meds, "r-o", ms=3, label="median (deciles)")
            ax.legend(fontsize=7)
        else:
            levels = list(dict.fromkeys(x))
            groups = [y[[xi == lv for xi in x]] for lv in levels]
            groups = [g[np.isfinite(g)] for g in groups]
            pos = np.arange(len(levels))
            ax.boxplot([g if g.size else [np.nan] for g in groups], positions=pos, widths=0.5)
            ax.plot(pos, [np.median(g) if g.size else np.nan for g in groups], "r-o", ms=3, label="median")
            ax.set_xticks(pos, [_fmt(v) for v in levels], rotation=30 if len(levels) > 6 else 0, fontsize=8)
            ax.legend(fontsize=7)
        ax.set_xlabel(key)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    _save(fig, path)


def _heatmap(kx: str, ky: str, xs: list, ys: list, name: str, y: list, path: Path) -> None:
    lx, ly = list(dict.fromkeys(xs)), list(dict.fromkeys(ys))
    z = np.full((len(ly), len(lx)), np.nan)
    for i, b in enumerate(ly):
        for j, a in enumerate(lx):
            v = np.array([yy for xx, yv, yy in zip(xs, ys, y) if xx == a and yv == b and yy is not None], float)
            v = v[np.isfinite(v)]
            if v.size:
                z[i, j] = np.median(v)
    fig = Figure(figsize=(1.1 * len(lx) + 3, 0.7 * len(ly) + 2), layout="constrained")
    ax = fig.subplots()
    im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(lx)), [_fmt(v) for v in lx], fontsize=8)
    ax.set_yticks(range(len(ly)), [_fmt(v) for v in ly], fontsize=8)
    for i in range(len(ly)):
        for j in range(len(lx)):
            if np.isfinite(z[i, j]):  # dark text on the bright end of viridis
                ax.text(j, i, f"{z[i, j]:.3g}", ha="center", va="center", fontsize=7,
                        color="k" if im.norm(z[i, j]) > 0.6 else "w")
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    ax.set_title(f"median {name}", fontsize=9)
    fig.colorbar(im, ax=ax)
    _save(fig, path)


def write_report(spec: StudySpec, out: Path, missing: dict[str, str] | None = None) -> Path:
    """Write ``<out>/summary.md`` and the plots from ``<out>/results.parquet``; ``missing``:
    {output: why} of outputs not found in the runs' summaries (listed first)."""
    table = read_table(out).to_pydict()
    params = list(spec.parameters)
    outputs = [c for c in table if c not in params and c not in META_COLUMNS and c not in TAIL_COLUMNS]
    status = table.get("status", [])
    ok = [i for i, s in enumerate(status) if s == "done"]
    failed = [i for i, s in enumerate(status) if s != "done"]
    plotted = [c for c in outputs if not is_timing(c) and _numeric([table[c][i] for i in ok])]
    lines = [f"# Study {spec.study_name}", ""] + ([spec.description, ""] if spec.description else []) + [
             f"- study file: `{spec.source}`", f"- scenario: `{spec.scenario}` ({spec.scenario_path})",
             f"- duration: {spec.duration if spec.duration is not None else 'the scenario’s'} s; seed {spec.seed}; "
             f"samples {spec.samples}",
             f"- cases in the table: {len(status)} ({len(ok)} done, {len(failed)} failed)", ""]
    for why in (missing or {}).values():
        lines += [f"**Warning**: {why}; fix `outputs:` and run the study again (no case re-runs).", ""]
    lines += ["## Parameters", "", "| key | kind | values |", "|---|---|---|"]
    for k, p in spec.parameters.items():
        lines.append(f"| `{k}` | {p.kind} | {getattr(p, p.kind)} |")
    if spec.set:
        lines += ["", "Fixed for every case: " + ", ".join(f"`{k}` = {v!r}" for k, v in spec.set.items())]
    lines += ["", "## Outputs over the cases done", "", "| output | median | mean | min | max |",
              "|---|---|---|---|---|"]
    for c in outputs:
        v = np.array([table[c][i] for i in ok if table[c][i] is not None], float) \
            if _numeric([table[c][i] for i in ok]) else np.array([])
        v = v[np.isfinite(v)]
        if v.size:
            lines.append(f"| `{c}` | {_fmt(float(np.median(v)))} | {_fmt(float(np.mean(v)))} | "
                         f"{_fmt(float(v.min()))} | {_fmt(float(v.max()))} |")
        else:
            lines.append(f"| `{c}` | - | - | - | - |")
    wall = [table["case_wall_time_s"][i] for i in ok if table["case_wall_time_s"][i] is not None]
    if wall:
        lines += ["", f"Case wall time: median {np.median(wall):.2f} s, total {np.sum(wall):.1f} s over "
                      f"{len({table['worker'][i] for i in ok})} worker process(es)."]
    axes = spec.axes
    if axes and plotted and ok:
        groups: dict[tuple, list[int]] = {}
        for i in ok:
            groups.setdefault(tuple(str(table[k][i]) for k in axes), []).append(i)
        lines += ["", "## Median per grid point", "",
                  "| " + " | ".join([f"`{k}`" for k in axes] + ["cases"] + [f"`{c}`" for c in plotted]) + " |",
                  "|" + "---|" * (len(axes) + 1 + len(plotted))]
        for gk, idx in list(groups.items())[:MAX_ROWS]:
            meds = []
            for c in plotted:
                v = np.array([table[c][i] for i in idx if table[c][i] is not None], float)
                v = v[np.isfinite(v)]
                meds.append(_fmt(float(np.median(v))) if v.size else "-")
            lines.append("| " + " | ".join(list(gk) + [str(len(idx))] + meds) + " |")
        if len(groups) > MAX_ROWS:
            lines.append(f"\n({len(groups) - MAX_ROWS} more grid points in the table)")
    plots = []
    if plotted and ok:
        for k in params:
            x = [table[k][i] for i in ok]
            random = spec.parameters[k].random
            path = out / f"plot_{_slug(k)}.png"
            _plot_parameter(k, random, x if (not random or _numeric(x)) else [str(v) for v in x],
                            {c: [table[c][i] for i in ok] for c in plotted}, path)
            plots.append(path.name)
        if len(axes) == 2:
            kx, ky = axes
            for c in plotted:
                path = out / f"heatmap_{_slug(c)}.png"
                _heatmap(kx, ky, [table[kx][i] for i in ok], [table[ky][i] for i in ok], c,
                         [table[c][i] for i in ok], path)
                plots.append(path.name)
    if plots:
        lines += ["", "## Plots", ""] + [f"![{p}]({p})" for p in plots]
    if failed:
        lines += ["", "## Failed cases", "", "| case | parameters | error |", "|---|---|---|"]
        for i in failed[:MAX_ROWS]:
            pv = ", ".join(f"{k}={_fmt(table[k][i])}" for k in params)
            err = str(table["error"][i]).replace("|", "\\|")
            lines.append(f"| {table['case'][i]} | {pv} | {err} |")
    path = out / "summary.md"
    write_atomic(path, "\n".join(lines) + "\n")
    return path
