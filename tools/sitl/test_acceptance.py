"""acceptance.py's choice of ground truth for PX4: the ULog's, unless its clock could not be mapped
onto the wall clock (then the recorder's, which is stamped on the wall clock as it arrives)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from acceptance import CLOCK_RATE_TOLERANCE, ulog_clock_maps  # noqa: E402


def test_a_ulog_clock_far_from_the_wall_clocks_is_not_mapped():
    assert ulog_clock_maps(1.0) and ulog_clock_maps(1.03) and ulog_clock_maps(0.98)
    assert not ulog_clock_maps(1.256) and not ulog_clock_maps(1.326)  # session 19's two bad fits
    assert not ulog_clock_maps(1.0 + 2 * CLOCK_RATE_TOLERANCE)
    assert not ulog_clock_maps(None)
