"""Real bearing-error model: fit it to the WiROS recording, replay it along the recording's own path, compare.

    .venv/bin/python bench/bench_error_model.py [--data DIR] [--seeds 8] [--no-fit]

Fits :class:`wiros.sim.bearing_errors.BearingErrorModel` with ``fit_wiros_recording`` (~1.5 min on one core; the
numbers it prints are the constants of ``BearingErrorModel.wiros_real``), then draws one link per AP at the
recording's own distances travelled and true AoAs for several seeds and prints a Markdown table of the recording's
statistics next to the model's (mean ± std over seeds). ``--no-fit`` replays the shipped default instead.
The data (UCSD non-commercial licence) is read from ``$WIROS_DATA`` or ``../shared/data``; nothing is copied.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wiros.sim.bearing_errors import BearingErrorModel  # noqa: E402
from wiros.sim.error_model_fit import fit_wiros_recording, replay  # noqa: E402
from wiros.sim.wiros_recording import error_statistics, load_wiros_recording  # noqa: E402

ROWS = [
    ("pooled median abs err (deg)", "median_deg", None),
    ("pooled p90 abs err (deg)", "p90_deg", None),
    ("p90 / median", "ratio", None),
    ("ACF 1/e length, pooled (m)", "acf_len_m", None),
    *[(f"ACF 1/e length, AP {ap} (m)", "acf_len_link_m", i) for i, ap in enumerate(("149", "151", "225", "227"))],
    *[(f"median abs err, AP {ap} (deg)", "median_link_deg", i) for i, ap in enumerate(("149", "151", "225", "227"))],
    ("bias spread: std over APs of median signed err (deg)", "bias_spread_deg", None),
    ("10 m window-mean spread (deg)", "window_spread_deg", None),
    ("mirror fraction (abs true AoA >= 30 deg)", "mirror_frac", None),
]


def _value(stats: dict, key: str, index: int | None) -> float:
    v = stats[key]
    return float(v if index is None else v[index])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = Path(os.environ.get("WIROS_DATA", ROOT.parent / "shared" / "data")) / "wiros_forward_localization"
    ap.add_argument("--data", type=Path, default=default, help="wiros_forward_localization directory")
    ap.add_argument("--seeds", type=int, default=8, help="replay seeds (default 8)")
    ap.add_argument("--no-fit", action="store_true", help="replay BearingErrorModel.wiros_real() without fitting")
    args = ap.parse_args(argv)

    rec = load_wiros_recording(args.data)
    if args.no_fit:
        model, label = BearingErrorModel.wiros_real(), "wiros_real() default"
    else:
        t0 = time.monotonic()
        model = fit_wiros_recording(args.data, verbose=True)
        label = "fitted now"
        print(f"fit took {time.monotonic() - t0:.0f} s; constants for BearingErrorModel.wiros_real():")
        print("    " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                 for k, v in model.to_dict().items()))
    print(f"robust 1-sigma {model.sigma_deg('robust'):.2f} deg, std {model.sigma_deg('std'):.2f} deg")

    real = error_statistics(rec.true_rad, rec.pred_rad, rec.distance_m)
    sims = [error_statistics(rec.true_rad, replay(model, rec, seed), rec.distance_m) for seed in range(args.seeds)]
    print(f"\n| statistic | real recording | model ({label}), mean ± std over {args.seeds} seeds |")
    print("|---|---|---|")
    for name, key, index in ROWS:
        vals = np.array([_value(s, key, index) for s in sims])
        print(f"| {name} | {_value(real, key, index):.3g} | {vals.mean():.3g} ± {vals.std():.2g} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
