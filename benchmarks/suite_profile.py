"""Where the test suite's time goes: per test, seconds of wall time, JAX tracing, lowering to
StableHLO and XLA compiling, and the persistent compilation cache's hits and misses.

A pytest plugin that listens to `jax.monitoring`'s events in every test process (the xdist
workers too; subprocesses the tests start are not seen: their time counts in their test's wall
time only), and a summary of what it wrote:

    PYTHONPATH=benchmarks PROFILE_OUT=/tmp/suite .venv/bin/python -m pytest -p suite_profile
    .venv/bin/python benchmarks/suite_profile.py /tmp/suite          # the table, longest first

Each test process writes PROFILE_OUT.<pid>.json when its session ends.
"""

from __future__ import annotations

import collections
import glob
import json
import os
import sys
import time

import pytest

_current = {"test": "collection"}
_totals: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)

COLUMNS = {  # summary column -> the event name's last part
    "wall": "wall",
    "trace": "jaxpr_trace_duration",
    "lower": "jaxpr_to_mlir_module_duration",
    "compile": "backend_compile_duration",
    "cache read": "cache_retrieval_time_sec",
    "hits": "n_cache_hits",
    "misses": "n_cache_misses",
}


def _on_duration(event: str, duration: float, **_) -> None:
    _totals[_current["test"]][event.rsplit("/", 1)[-1]] += duration


def _on_event(event: str, **_) -> None:
    if "compilation_cache" in event:
        _totals[_current["test"]]["n_" + event.rsplit("/", 1)[-1]] += 1


@pytest.hookimpl(trylast=True)
def pytest_configure(config):
    from jax import monitoring  # imported after tests/conftest.py has set the cache variables

    monitoring.register_event_duration_secs_listener(_on_duration)
    monitoring.register_event_listener(_on_event)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current["test"] = item.nodeid
    start = time.perf_counter()
    yield
    _totals[item.nodeid]["wall"] += time.perf_counter() - start


def pytest_sessionfinish(session):
    out = os.environ.get("PROFILE_OUT", "/tmp/suite_profile")
    with open(f"{out}.{os.getpid()}.json", "w") as f:
        json.dump(_totals, f, indent=1)


def summary(prefix: str) -> str:
    rows: dict[str, dict] = {}
    for path in glob.glob(f"{prefix}.*.json"):
        with open(path) as f:
            rows.update(json.load(f))
    if not rows:
        raise SystemExit(f"no {prefix}.<pid>.json files: run pytest with -p suite_profile first")
    lines = [f"{'test':70s} " + " ".join(f"{c:>10s}" for c in COLUMNS)]
    total: collections.Counter = collections.Counter()
    for name, row in sorted(rows.items(), key=lambda kv: -kv[1].get("wall", 0.0)):
        total.update({k: row.get(k, 0.0) for k in COLUMNS.values()})
        lines.append(
            f"{name[-70:]:70s} " + " ".join(f"{row.get(k, 0.0):10.1f}" for k in COLUMNS.values())
        )
    lines.append(f"{'TOTAL':70s} " + " ".join(f"{total[k]:10.1f}" for k in COLUMNS.values()))
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: python benchmarks/suite_profile.py PROFILE_OUT")
    print(summary(sys.argv[1]))
