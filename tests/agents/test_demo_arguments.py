"""The demonstrations enter the runner's init program as arguments, not constants: the lowered
program does not grow with them, and its carry is the constants' bit for bit
(synjax.runner.lanes.init_program, ExpertSetup.with_demonstrations)."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest
from small_run import small

from synjax.data import Demonstrations
from synjax.runner import lanes as runner_lanes
from synjax.runner.lanes import expert_sources, init_lanes, init_program, program_inputs


def _demos_file(tmp_path: Path, rows: int) -> Path:
    """`rows` CliffCircular-shaped demonstration rows (0/1 windows), episodes of 100 steps."""
    rng = np.random.default_rng(rows)
    done = np.zeros(rows, np.int8)
    done[99::100] = 1
    demos = Demonstrations(
        obs=rng.integers(0, 2, (rows, 25)),
        act=rng.integers(0, 5, rows),
        rew=np.zeros(rows, np.float32),
        done=done,
        episode=np.repeat(np.arange(rows // 100), 100),
    )
    return demos.save(tmp_path / f"demos_{rows}.npz")


def _program(tmp_path: Path, rows: int, **kw):
    """The trainer, keys, hyperparameters and expert sources of a dynamic and a static lane
    pair on `rows` demonstration rows (the two methods' seeds share their initial experts)."""
    path = str(_demos_file(tmp_path, rows))
    common = dict(demos=path, dataset_capacity=rows + 1000, n_seeds=2, **kw)
    configs = {"dynamic": small(**common), "static": small(method="ppo_static_bc", **common)}
    trainer, keys, hp, _ = program_inputs(configs)
    return trainer, keys, hp, expert_sources(keys, hp)


def test_the_init_program_does_not_grow_with_the_demonstrations(tmp_path):
    sizes = {}
    for rows in (1_000, 40_000):
        trainer, keys, hp, sources = _program(tmp_path, rows)
        sizes[rows] = len(init_program(trainer, sources, None).lower(keys, hp).as_text())
    assert abs(sizes[40_000] - sizes[1_000]) < 2_000  # the shapes' digits, not 4 MB of rows
    # As constants, the same program holds every row (and is refused above a bound).
    held = jax.jit(lambda k, h: init_lanes(trainer, k, h, sources)).lower(keys, hp).as_text()
    assert len(held) > sizes[40_000] + 40_000 * 25 * 4


def test_the_init_program_gives_the_carry_of_the_constants(tmp_path):
    trainer, keys, hp, sources = _program(tmp_path, 1_000)
    assert sources == (0, 1, 0, 1)  # the static lanes take the dynamic lanes' experts
    by_arguments = init_program(trainer, sources, None)(keys, hp)
    by_constants = jax.jit(lambda k, h: init_lanes(trainer, k, h, sources))(keys, hp)
    a, b = jax.tree.leaves(by_arguments), jax.tree.leaves(by_constants)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_many_demonstrations_as_constants_are_refused(tmp_path, monkeypatch):
    trainer, keys, hp, sources = _program(tmp_path, 1_000)
    monkeypatch.setattr(runner_lanes, "CONSTANT_DEMO_BYTES", 50_000)  # 1000 rows: 104 KB
    with pytest.raises(
        ValueError,
        match=r"1000 demonstration rows \(0 MiB\) would be constants of the compiled init "
        r"program, above 0 MiB .*lanes\.init_program, which takes them as arguments",
    ):
        jax.eval_shape(lambda k, h: init_lanes(trainer, k, h, sources), keys, hp)
    jax.eval_shape(init_program(trainer, sources, None), keys, hp)  # arguments: any size
    with pytest.raises(ValueError, match=r"demonstrations of shapes \(3, 25\), \(3,\): expected"):
        trainer.expert.with_demonstrations(np.zeros((3, 25), np.float32), np.zeros(3, np.int32))
