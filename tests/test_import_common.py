"""The importers' shared timestamp rule (train/importers/common.py)."""
import numpy as np

from train.importers.common import increasing_mask, seconds


def test_kept_times_stay_distinct_in_the_drive_logs_microseconds():
    """Kept samples are >= 1 µs apart, so after any integer origin and the drive log's rounding
    to microseconds they still strictly increase; repeats and steps back are dropped."""
    t = np.array([999_999_900, 1_000_000_100, 1_000_000_900, 1_000_001_000, 1_000_000_500, 1_000_005_000])
    keep = increasing_mask(t)
    assert keep.tolist() == [True, False, True, False, False, True]
    for origin in (0, 400, 999_999_450, 999_999_900):
        written = [f"{x:.6f}" for x in seconds(t[keep], origin)]
        assert all(float(b) > float(a) for a, b in zip(written, written[1:])), (origin, written)
