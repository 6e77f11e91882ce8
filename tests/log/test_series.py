"""The mission-rate time series: whole rows only, however a run is stopped."""

from __future__ import annotations

import numpy as np
import pytest

from qr01.log.series import COLUMNS, SeriesRecorder, column_arrays
from qr01.ports import MissionRecord, MissionStatus, Odometry, RecordTruth


def _record(t: float) -> MissionRecord:
    z = np.zeros(3)
    odom = Odometry(t, np.array([t, 0.0, 1.0]), np.array([1.0, 0, 0, 0]), z, z, z)
    status = MissionStatus("transit", 0, 1, None)
    return MissionRecord(t, odom, status, None, RecordTruth(True, 10.0, 90.0))


def test_a_row_interrupted_halfway_is_dropped_and_the_whole_rows_kept():
    """A signal (KeyboardInterrupt) can land between two of a row's appends; writing the
    ragged columns then failed in pyarrow ("expected length 502 but got length 501") and the
    interrupted run lost its time series."""
    series = SeriesRecorder()
    for k in range(3):
        series.on_record(_record(0.04 * k))
    for c in COLUMNS[:7]:  # the 4th row, interrupted after 7 of its columns
        series.cols[c].append(0.0)
    arrays = series.arrays()
    assert {len(v) for v in arrays.values()} == {3}
    assert arrays["t"] == pytest.approx([0.0, 0.04, 0.08])
    assert arrays["x"] == pytest.approx([0.0, 0.04, 0.08])
    assert np.isnan(arrays["est_sd_x"]).all()  # truth mode: no estimate, NaN, not missing


def test_column_arrays_of_nothing():
    assert column_arrays({}) == {}
    assert column_arrays({"t": []})["t"].shape == (0,)
