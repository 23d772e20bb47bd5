"""The bounded soak (``bench/soak.py``) for 8 s in CI: a 1 kHz bag replayed through estimator_node
into ``msg_tools record``, every input accounted for from the final /diagnostics, the recorded bag
complete and readable, the estimator's RSS flat. ``python -m bench.soak --duration 60`` is the
long version.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from bench.soak import check, format_result, run_soak

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_soak_accounts_for_every_input_and_records_every_output(tmp_path: Path) -> None:
    result = run_soak(tmp_path / "soak", duration_s=8.0, rate_hz=1000.0, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    failures = check(result)
    print(format_result(result, failures))
    assert failures == []
    assert result.sent == [8000, 8000]
    assert result.count("published") > 0 and result.recorded_configurations > 0
    assert result.count("time jumps") == 0 and "future_stamp" not in result.rejected  # sim time, one pass
    assert len(result.rss_kib) == 3 and result.bag_problems == []
