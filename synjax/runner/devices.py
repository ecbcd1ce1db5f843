"""Process setup before anything compiles: the persistent compilation cache and the CPU split.

Settings of the JAX process, not of a run, so importing the runner starts no backend; see
docs/configuration.md (devices).
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

import jax
from jax._src import xla_bridge


def use_compilation_cache(path: str | os.PathLike | None) -> None:
    """Keep compiled programs in `path` (JAX's persistent cache; trusted code: keep it where only
    you can write). None, "" or a set `JAX_COMPILATION_CACHE_DIR` change nothing."""
    if not path or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    Path(path).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def default_compilation_cache() -> Path:
    """`$XDG_CACHE_HOME/synjax/xla`, or `~/.cache/synjax/xla`."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "synjax" / "xla"


# XLA:CPU ends the process when one device reaches a collective 40 s after another, which lanes
# of unequal work or a busy machine bring about: wait instead, and warn after 10 minutes.
PATIENT_COLLECTIVES = {
    "xla_cpu_collective_call_warn_stuck_timeout_seconds": 600,
    "xla_cpu_collective_call_terminate_timeout_seconds": 86_400,
}


def make_collectives_patient() -> None:
    """Add `PATIENT_COLLECTIVES` to XLA_FLAGS (before the backend starts), where not set."""
    flags = os.environ.get("XLA_FLAGS", "")
    extra = [
        f"--{name}={value}" for name, value in PATIENT_COLLECTIVES.items() if name not in flags
    ]
    if extra:
        os.environ["XLA_FLAGS"] = " ".join([flags, *extra]).strip()


def configure_cpu_devices(n_lanes: int, requested: int = 0) -> int:
    """Split the CPU into XLA devices (one per core, at most one per lane) before the backend
    starts, unless XLA_FLAGS sets a count; returns the count chosen (1: nothing done). After
    the start, a `requested` count it cannot give is an error, an automatic one a warning."""
    if not xla_bridge.backends_are_initialized():
        make_collectives_patient()
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return 1
    if requested:
        n = requested
        if requested > n_lanes:
            print(
                f"warning: devices = {requested} for {n_lanes} lane(s): {requested - n_lanes} "
                "padding lane(s), copies of lane 0, are trained and dropped; at most one "
                "device per lane wastes nothing",
                file=sys.stderr,
            )
    else:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        n = max(1, min(cores or 1, n_lanes))
    if xla_bridge.backends_are_initialized():
        have = jax.local_device_count()
        if requested and have != requested:
            raise RuntimeError(
                f"devices = {requested} requested, but the JAX backend has already started with "
                f"{have} device(s); choose the device count before anything runs JAX"
            )
        if n > have and jax.default_backend() == "cpu":
            warnings.warn(
                f"{n_lanes} lanes could use {n} CPU devices, but the JAX backend has already "
                f"started with {have}: something ran JAX before configure_cpu_devices",
                stacklevel=2,
            )
        return 1
    if n > 1:
        jax.config.update("jax_num_cpu_devices", n)
    return n
