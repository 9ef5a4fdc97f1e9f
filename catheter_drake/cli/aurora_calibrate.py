"""Fit the tracker-to-world calibration from point pairs and save it.

    python -m catheter_drake.cli.aurora_calibrate pairs.csv calibration.yaml [--units mm]

``pairs.csv``: one pair per row, ``tracker_x,tracker_y,tracker_z,world_x,world_y,world_z``
(a header row is allowed), in ``--units`` (m or mm). At least 3 non-collinear pairs
(the paper used 7). Prints the RMS residual and each pair's residual; warns about outliers.
The output file (.yaml/.yml/.json) is what ``AuroraTracker(calibration=...)`` loads.
"""
import argparse
import sys

import numpy as np

from catheter_drake.devices.aurora.calibration import fit_rigid


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("pairs")
    ap.add_argument("output")
    ap.add_argument("--units", choices=("m", "mm"), default="mm")
    a = ap.parse_args(argv)
    rows = []
    with open(a.pairs) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            try:
                vals = [float(v) for v in line.split(",")]
            except ValueError:
                if n == 1:
                    continue  # header
                raise SystemExit(f"{a.pairs}:{n}: not six numbers: {line!r}")
            if len(vals) != 6:
                raise SystemExit(f"{a.pairs}:{n}: expected 6 values, got {len(vals)}")
            rows.append(vals)
    data = np.array(rows) * (1e-3 if a.units == "mm" else 1.0)
    if data.ndim != 2 or len(data) < 3:
        raise SystemExit(f"{a.pairs}: need at least 3 point pairs, found {len(rows)}")
    cal = fit_rigid(data[:, :3], data[:, 3:])
    for i, r in enumerate(cal.residuals_m):
        print(f"pair {i}: residual {r * 1e3:.3f} mm{'  <-- outlier' if i in cal.outliers else ''}")
    print(f"RMS residual {cal.rms_residual_m * 1e3:.3f} mm over {len(data)} pairs")
    cal.save(a.output)
    print(f"saved {a.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
