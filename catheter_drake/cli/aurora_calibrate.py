"""Fit the tracker-to-world calibration from point pairs and save it.

    python -m catheter_drake.cli.aurora_calibrate pairs.csv calibration.yaml [--units mm]

``pairs.csv``: one pair per row, ``tracker_x,tracker_y,tracker_z,world_x,world_y,world_z``
(a header row is allowed), in ``--units`` (m or mm). At least 3 non-collinear pairs
(the paper used 7). Prints the RMS residual and each pair's residual; warns about outliers.
The output file (.yaml/.yml/.json) is what ``AuroraTracker(calibration=...)`` loads; it is
written under a temporary name and renamed when complete. A missing or malformed CSV, or
pairs that do not determine a rotation: one ``error:`` line, exit status 2, nothing written.
"""
import sys
import warnings
from pathlib import Path

import numpy as np

from catheter_drake.cli.common import Parser, UsageError, guard
from catheter_drake.devices.aurora.calibration import CalibrationWarning, fit_rigid


def read_pairs(path: str) -> list[list[float]]:
    """Rows of six numbers from ``path`` (a header row, blank lines and ``#`` comments allowed)."""
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise UsageError(f"{path}: cannot be read ({e.strerror})") from e
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            vals = [float(v) for v in line.split(",")]
        except ValueError:
            if not rows and n == 1:
                continue  # header
            raise UsageError(f"{path}:{n}: not six numbers: {line!r}") from None
        if len(vals) != 6:
            raise UsageError(f"{path}:{n}: expected 6 values, got {len(vals)}")
        if not all(np.isfinite(vals)):
            raise UsageError(f"{path}:{n}: values must be finite numbers: {line!r}")
        rows.append(vals)
    if len(rows) < 3:
        raise UsageError(f"{path}: need at least 3 point pairs, found {len(rows)}")
    return rows


@guard
def main(argv=None):
    ap = Parser(prog="catheter-aurora-calibrate", description=__doc__)
    ap.add_argument("pairs")
    ap.add_argument("output")
    ap.add_argument("--units", choices=("m", "mm"), default="mm")
    a = ap.parse_args(argv)
    out = Path(a.output)
    if out.suffix not in (".yaml", ".yml", ".json"):
        raise UsageError(f"{out}: the calibration file must end in .yaml, .yml or .json")
    data = np.array(read_pairs(a.pairs)) * (1e-3 if a.units == "mm" else 1.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", CalibrationWarning)
        try:
            cal = fit_rigid(data[:, :3], data[:, 3:])
        except ValueError as e:
            raise UsageError(f"{a.pairs}: {e}") from e
    for i, r in enumerate(cal.residuals_m):
        print(f"pair {i}: residual {r * 1e3:.3f} mm{'  <-- outlier' if i in cal.outliers else ''}")
    print(f"RMS residual {cal.rms_residual_m * 1e3:.3f} mm over {len(data)} pairs")
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    cal.save(out)
    print(f"saved {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
