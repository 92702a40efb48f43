"""`fxt bench` runs and reports its figures (a smoke test: speed itself is never asserted)."""

import json
import subprocess
import sys


def test_bench_quick_cascade_reports_the_documented_keys():
    proc = subprocess.run([sys.executable, "-m", "gcs", "bench", "--quick", "--only", "cascade", "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    obj = json.loads(proc.stdout)
    for key in ("cascade_step_us_p50", "cascade_step_us_p99", "numpy_step_us_p50", "machine"):
        assert key in obj
    assert obj["cascade_step_us_p50"] > 0


def test_bench_unknown_subset_is_a_usage_error():
    proc = subprocess.run([sys.executable, "-m", "gcs", "bench", "--only", "warp"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and "unknown benchmark" in proc.stderr
