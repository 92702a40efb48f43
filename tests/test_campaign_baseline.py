"""The campaign's metrics stay those of the earlier implementations (issue 14).

tests/fixtures/campaign_baseline/ holds the rows of a fixed sample of campaign tasks (paper matrix
and evidence, robustness sweeps, noisy Monte Carlo draws) computed by two earlier implementations:
campaign_rows.json by the pure-Python core (before the compiled kernels), campaign_rows_main.json
by the compiled kernels stepped once per control period from Python (before the closed loop ran
in one kernel call). Every numeric metric of every row must agree with both within 1e-6
relative, every other column exactly.
"""

import json
import math
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent / "fixtures" / "campaign_baseline"))
from make import sample_tasks  # noqa: E402

from gcs.campaign.tasks import run_task  # noqa: E402

FIXTURES = pathlib.Path(__file__).parent / "fixtures" / "campaign_baseline"
REL = 1e-6
ABS = 1e-12  # for metrics that are exactly 0 (or ~1e-15 round-off) in the fixture

BASELINE = json.loads((FIXTURES / "campaign_rows.json").read_text())  # pure-Python core
MAIN = json.loads((FIXTURES / "campaign_rows_main.json").read_text())  # per-period kernels (9b9ed59)
TASKS = sample_tasks()


@pytest.mark.parametrize("fixture", [BASELINE, MAIN], ids=["pure-python", "per-period"])
def test_the_sample_is_the_fixtures(fixture):
    assert [t.task_id for _, t in TASKS] == [r["task_id"] for r in fixture]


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


@pytest.mark.parametrize("i", range(len(BASELINE)), ids=lambda i: BASELINE[i]["task_id"])
def test_campaign_row_equals_the_baseline(i):
    _, task = TASKS[i]
    got = run_task(task).row
    assert _mismatches(got, BASELINE[i]["row"]) == []
    assert _mismatches(got, MAIN[i]["row"]) == []
