"""The stability suite against its recorded rates (slow: about 20 minutes on 2 cores).

    .venv/bin/python -m pytest -m slow tests/test_stability.py

Each failure mode's rate is measured again with the recorded number of seeds; one that is worse
than recorded (meshfusion/eval/stability_baseline.json) fails, naming the group and the rate.
"""

import json

import pytest

pytestmark = pytest.mark.slow


def test_no_failure_rate_got_worse_than_recorded(tmp_path):
    from meshfusion.eval.stability import BASELINE, regressions, run_suite

    baseline = json.loads(BASELINE.read_text())
    results = run_suite(tmp_path / "stability", seeds=baseline["seeds"])
    worse = regressions(results, baseline)
    assert not worse, "\n".join(worse)
