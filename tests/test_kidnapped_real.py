"""Kidnapped-robot localizer on the real WiROS forward-localization data (skipped when absent).

Baselines from the research notes (processing_node.md §6.3, original localize.py pipeline with real RSSI weights):
median 1.189 m, p90 5.099 m. Snapshot mode must beat both; track mode must reach a 0.8 m median.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_file

from wiros.cli import main as wiros_main
from kidnapped.datasets import export_forward_localization
from kidnapped.solver import read_fixes_csv

AP_IDS = ["149", "151", "225", "227"]
BASELINE_MEDIAN_M = 1.189
BASELINE_P90_M = 5.099


def _root():
    return data_file("wiros_forward_localization/gnd/gnd_149.npz").parents[1]


def _errors(fixes: np.ndarray, t: np.ndarray, truth: np.ndarray, max_age_s: float) -> tuple[np.ndarray, float]:
    """Sample-and-hold the fixes onto the ground-truth steps; return errors and coverage (steps with a fresh fix)."""
    k = np.searchsorted(fixes[:, 0], t, side="right") - 1
    fresh = (k >= 0) & (t - fixes[np.maximum(k, 0), 0] <= max_age_s)
    e = np.linalg.norm(fixes[np.maximum(k, 0), 1:3] - truth, axis=1)
    return e[fresh], float(fresh.mean())


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("wiros_fl")
    return export_forward_localization(_root(), out, AP_IDS, sigma_deg=7.0)


def _run(exported, mode: str, tmp_path) -> np.ndarray:
    out = tmp_path / f"fixes_{mode}.csv"
    rc = wiros_main(["localize", "--aps", str(exported["aps_yaml"]), "--bearings", str(exported["bearings_csv"]),
                     "--out", str(out), "--mode", mode])
    assert rc == 0
    return read_fixes_csv(out)


@pytest.mark.slow
def test_snapshot_beats_original_pipeline(exported, tmp_path):
    fixes = _run(exported, "snapshot", tmp_path)
    e, coverage = _errors(fixes, exported["t"], exported["truth_xy"], max_age_s=3.0)
    assert coverage > 0.999
    assert np.median(e) < BASELINE_MEDIAN_M
    assert np.percentile(e, 90) < BASELINE_P90_M
    assert e.max() < 20.0
    assert np.all(np.isnan(fixes[:, 3]))                # no robot-side bearings: yaw unobservable, left empty


@pytest.mark.slow
def test_snapshot_fix_at_every_epoch_with_two_aps(exported, tmp_path):
    from wiros.bearing.io import read_bearings_csv
    from kidnapped.aps import load_aps
    from kidnapped.config import LocalizerConfig
    from kidnapped.snapshot import gather_windows
    from kidnapped.solver import split_bearings

    fixes = _run(exported, "snapshot", tmp_path)
    b, _ = split_bearings(load_aps(exported["aps_yaml"]), read_bearings_csv(exported["bearings_csv"]), None)
    epochs = np.unique(b.t)
    *_, newest, _ = gather_windows(b, 4, epochs, LocalizerConfig())
    eligible = epochs[(newest >= 0).sum(1) >= 2]
    assert len(eligible) > 0.9 * len(epochs)
    np.testing.assert_array_equal(np.round(fixes[:, 0], 6), np.round(eligible, 6))


@pytest.mark.slow
def test_track_mode_median(exported, tmp_path):
    fixes = _run(exported, "track", tmp_path)
    e, coverage = _errors(fixes, exported["t"], exported["truth_xy"], max_age_s=0.25)
    snap = _run(exported, "snapshot", tmp_path)
    e_snap, _ = _errors(snap, exported["t"], exported["truth_xy"], max_age_s=3.0)
    assert coverage > 0.99
    assert np.median(e) <= 0.8
    assert np.percentile(e, 90) <= np.percentile(e_snap, 90)     # smoothing must not buy the median with the tail
    assert e.max() <= e_snap.max()


def test_exact_bearings_give_exact_fixes(tmp_path):
    ex = export_forward_localization(_root(), tmp_path, AP_IDS, source="gnd")
    rc = wiros_main(["localize", "--aps", str(ex["aps_yaml"]), "--bearings", str(ex["bearings_csv"]),
                     "--out", str(tmp_path / "f.csv")])
    assert rc == 0
    fixes = read_fixes_csv(tmp_path / "f.csv")
    # Fixes at the bearing epochs themselves: compare with the truth at the same instants.
    idx = np.clip(np.searchsorted(ex["t"], fixes[:, 0] - 5e-6), 0, len(ex["t"]) - 1)
    e = np.linalg.norm(fixes[:, 1:3] - ex["truth_xy"][idx], axis=1)
    assert np.median(e) < 0.05
