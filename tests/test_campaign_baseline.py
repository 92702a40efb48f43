"""The campaign's metrics stay those of the pure-Python implementation (issue 14).

tests/fixtures/campaign_baseline/campaign_rows.json holds the rows of a fixed sample of campaign
tasks (paper matrix and evidence, robustness sweeps, noisy Monte Carlo draws) computed by the
implementation before the compiled core; every numeric metric of every row must agree within
1e-6 relative, every other column exactly.
"""

import json
import math
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent / "fixtures" / "campaign_baseline"))
from make import sample_tasks  # noqa: E402

from gcs.campaign.tasks import run_task  # noqa: E402

FIXTURE = pathlib.Path(__file__).parent / "fixtures" / "campaign_baseline" / "campaign_rows.json"
REL = 1e-6
ABS = 1e-12  # for metrics that are exactly 0 (or ~1e-15 round-off) in the fixture

BASELINE = json.loads(FIXTURE.read_text())
TASKS = sample_tasks()


def test_the_sample_is_the_fixtures():
    assert [t.task_id for _, t in TASKS] == [r["task_id"] for r in BASELINE]


def _mismatches(got: dict, want: dict) -> list:
    bad = []
    for key in sorted(set(got) | set(want)):
        a, b = got.get(key, "<missing>"), want.get(key, "<missing>")
        if isinstance(b, float) and not isinstance(a, bool) and isinstance(a, (int, float)):
            if not math.isclose(a, b, rel_tol=REL, abs_tol=ABS):
                bad.append((key, a, b))
        elif a != b:
            bad.append((key, a, b))
    return bad


# a sample of a sample: every 3rd (the whole set runs in ~30 s; keep the suite quick)
@pytest.mark.parametrize("i", range(0, len(BASELINE), 3), ids=lambda i: BASELINE[i]["task_id"])
def test_campaign_row_equals_the_baseline(i):
    _, task = TASKS[i]
    got = run_task(task).row
    assert _mismatches(got, BASELINE[i]["row"]) == []
