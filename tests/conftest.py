"""Test-session settings: one persistent JAX compilation cache for the whole session.

Most of the suite's time is XLA compilation, and many tests compile the same small programs
(the runner's, the trainer's, the env's) again in a new `jit` or in a CLI subprocess. The
controller process points `JAX_COMPILATION_CACHE_DIR` at a fresh temporary directory before
anything imports JAX; the test processes (pytest-xdist workers) and the subprocesses they start
inherit it, so a program compiled once is loaded from the cache afterwards (the same
executable: results are unchanged). Every program is kept, however small: the suite's many
tiny ones (an eager `add`, a `broadcast_in_dim`) recur across tests, and keeping only those that
took half a second or more to compile made the suite slower (docs/benchmarks.md). The directory
is removed when the session ends.

It also sets `JAX_DISABLE_MOST_OPTIMIZATIONS=1` (unless the caller chose a value): XLA then
skips its costly LLVM optimisations, which cuts the compile time of the suite's many small
programs by about a third, and most of those programs run for well under a second. The
programs compute the same things (tests compare runs with each other at this one setting, and
against references within their stated tolerances); the numbers in docs/ and results/ come
from the default optimisation. The test processes and their subprocesses inherit it.

And it adds the patient-collective flags to XLA_FLAGS, as the CLI does in its own process
(`synjax.runner.devices.make_collectives_patient`): XLA_FLAGS are part of a compiled program's
cache key, so with the same flags a CLI subprocess loads the programs the test processes compiled
(and the other way round) instead of compiling them again.
"""

from __future__ import annotations

import os
import shutil
import tempfile

_SESSION_VARS = {
    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
    "JAX_DISABLE_MOST_OPTIMIZATIONS": "1",
}


def pytest_configure(config):
    if hasattr(config, "workerinput") or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return  # a worker (it inherited the controller's) or a cache chosen by the caller
    cache = tempfile.mkdtemp(prefix="synjax-test-jax-cache-")
    config._synjax_cache = cache
    os.environ["JAX_COMPILATION_CACHE_DIR"] = cache
    for k, v in _SESSION_VARS.items():
        os.environ.setdefault(k, v)
    # Imported here, after the variables above: JAX reads its JAX_* variables when it is imported.
    from synjax.runner.devices import make_collectives_patient

    make_collectives_patient()


def pytest_unconfigure(config):
    cache = getattr(config, "_synjax_cache", None)
    if cache is not None:
        shutil.rmtree(cache, ignore_errors=True)


# The files whose tests take longest, first: `--dist loadfile` hands the files to the
# workers in collection order, so a long file collected last would run alone at the end while
# the others idle (longest-first keeps the workers' ends close). The measured times are
# in docs/benchmarks.md ("The test suite").
LONGEST_FIRST = (
    "tests/test_sweep.py",
    "tests/test_runner.py",
    "tests/agents/test_networks.py",
    "tests/test_interrupts.py",
    "tests/test_loggers.py",
    "tests/test_evaluate.py",
    "tests/agents/test_ppo.py",
    "tests/agents/test_evaluation.py",
    "tests/test_run_safety.py",
    "tests/envs/river/test_river_reference.py",
    "tests/test_experiments.py",
    "tests/agents/test_synergy.py",
    "tests/envs/river/test_river_rules.py",
    "tests/envs/river/test_river_camera.py",
    "tests/data/test_cliff_demonstrator.py",
    "tests/envs/river/test_river_pilot.py",
    "tests/data/test_buffer.py",
    "tests/envs/test_state_obs.py",
    "tests/envs/river/test_river_render.py",
    "tests/envs/test_cliff_circular.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    last = len(rank)

    def file_rank(item) -> int:
        try:
            return rank.get(item.path.relative_to(config.rootpath).as_posix(), last)
        except ValueError:  # a test outside the repository
            return last

    items.sort(key=file_rank)  # stable: the other files, and the tests in a file, keep their order
