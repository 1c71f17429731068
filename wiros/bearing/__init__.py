"""Bearing estimation: preprocessing, calibration, estimators and the frame -> bearing pipeline.

Public API::

    from wiros.bearing import Bearing, read_bearings_csv, write_bearings_csv
"""

from wiros.bearing.io import read_bearings_csv, write_bearings_csv
from wiros.bearing.types import Bearing, Profile

__all__ = ["Bearing", "Profile", "read_bearings_csv", "write_bearings_csv"]
