"""Summaries evaluate writes to report.json."""

from __future__ import annotations

import math

from gpsguard_tools.metrics import delay_summary


def test_the_delay_summary_counts_a_missed_run_as_never() -> None:
    nan = math.nan
    summary = delay_summary([40.0, nan, 10.0, 70.0, nan])
    assert summary["median"] == 40.0  # over the three runs that alarmed
    assert summary["median_counting_missed"] == 70.0  # 10, 40, 70, never, never
    assert summary["sorted"] == [10.0, 40.0, 70.0, None, None]
    # when half or more never alarm, the median of all runs is never
    assert delay_summary([5.0, nan])["median_counting_missed"] is None
    assert delay_summary([nan, nan]) == {"median": None, "median_counting_missed": None,
                                         "sorted": [None, None]}
    assert delay_summary([]) == {"median": None, "median_counting_missed": None, "sorted": []}
