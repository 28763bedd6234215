"""Rates print as people write them, with Wilson's 95% interval written out by hand."""

from __future__ import annotations

import math

import pytest

from lerobot_vlact.success_rate import eval_rate_text, rate_text, wilson_interval


def test_one_of_three_reads_as_a_person_writes_it():
    # Wilson, z = 1.96, p = 1/3, n = 3: (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)
    z, p, n = 1.959963984540054, 1 / 3, 3
    low = (p + z * z / 6 - z * math.sqrt(p * (1 - p) / 3 + z * z / 36)) / (1 + z * z / 3)
    high = (p + z * z / 6 + z * math.sqrt(p * (1 - p) / 3 + z * z / 36)) / (1 + z * z / 3)
    assert wilson_interval(1, 3) == pytest.approx((low, high))
    assert (round(100 * low), round(100 * high)) == (6, 79)
    assert rate_text(1, 3) == "1 / 3 (33%; 95% interval 6-79%)"


def test_all_or_nothing_keeps_the_interval_inside_zero_and_one():
    assert rate_text(0, 10) == "0 / 10 (0%; 95% interval 0-28%)"
    assert rate_text(20, 20) == "20 / 20 (100%; 95% interval 84-100%)"


def test_eval_info_overall_block():
    assert eval_rate_text({"pc_success": 33.33333333333333, "n_episodes": 3}) == rate_text(1, 3)
    with pytest.raises(KeyError, match="n_episodes"):
        eval_rate_text({"pc_success": 50.0})
    with pytest.raises(ValueError, match="4 of 3"):
        rate_text(4, 3)
