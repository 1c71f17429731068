"""Bearing estimation: preprocessing, calibration, estimators and the frame -> bearing pipeline.

Public API::

    from wiros.bearing import (Bearing, Profile, read_bearings_csv, write_bearings_csv,   # types + CSV
                               preprocess, BearingPipeline, make_estimator, ALGORITHMS,    # estimation
                               Calibration, CalibrationStore, calibrate_wireless, calibrate_splitter,
                               save_calibration, load_calibration)
"""

from wiros.bearing.algorithms import ALGORITHMS, BearingEstimator, Estimate, Grid, make_estimator
from wiros.bearing.calibration import (Calibration, CalibrationStore, calibrate_splitter, calibrate_wireless,
                                       load_calibration, save_calibration)
from wiros.bearing.io import read_bearings_csv, write_bearings_csv
from wiros.bearing.pipeline import BearingPipeline
from wiros.bearing.preprocess import Prepared, preprocess
from wiros.bearing.types import Bearing, Drop, Profile

__all__ = ["ALGORITHMS", "Bearing", "Drop", "BearingEstimator", "BearingPipeline", "Calibration", "CalibrationStore",
           "Estimate", "Grid", "Prepared", "Profile", "calibrate_splitter", "calibrate_wireless",
           "load_calibration", "make_estimator", "preprocess", "read_bearings_csv", "save_calibration",
           "write_bearings_csv"]
