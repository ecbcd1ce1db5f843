"""`synjax.gymnasium.make_vec` under Gymnasium's own vector wrappers and vector envs: episode
statistics exactly those a hand-rolled loop sums, observation wrappers, the modes they refuse,
processes (fork refused), and Gymnasium's module-prefixed ids."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
from gymnasium.wrappers import vector as wrappers  # noqa: E402

from synjax import gymnasium as sg  # noqa: E402

SAME, NEXT = gym.vector.AutoresetMode.SAME_STEP, gym.vector.AutoresetMode.NEXT_STEP
# Short episodes (falls off a cliff, or the 6-step limit) so that every env ends several.
CLIFF = dict(num_envs=8, max_steps_in_episode=6)
STEPS = 40
OLD_GYMNASIUM = sg.GYMNASIUM_VERSION < (1, 4)


def _actions():
    return np.random.default_rng(0).integers(0, 5, (STEPS, CLIFF["num_envs"]))


def _hand_rolled(mode):
    """(env, return, length) of every episode that ended, in order, summed from the rewards and
    flags of a bare `make_vec` (seed 0, `_actions()`): in NEXT_STEP the step after an episode's
    end is its env's reset, which belongs to no episode."""
    venv = sg.make_vec("CliffCircular-v0", autoreset_mode=mode, **CLIFF)
    venv.reset(seed=0)
    returns, lengths = np.zeros(venv.num_envs), np.zeros(venv.num_envs, int)
    resetting = np.zeros(venv.num_envs, bool)
    episodes = []
    for actions in _actions():
        _, rewards, terminations, truncations, _ = venv.step(actions)
        counted = ~resetting if mode is NEXT else np.ones(venv.num_envs, bool)
        returns[counted] += rewards[counted]
        lengths[counted] += 1
        done = terminations | truncations
        for i in np.flatnonzero(done):
            episodes.append((int(i), float(returns[i]), int(lengths[i])))
        returns[done], lengths[done] = 0.0, 0
        resetting = done
    return episodes


def _recorded(mode):
    """The same episodes as `RecordEpisodeStatistics` over `make_vec` reports them."""
    venv = wrappers.RecordEpisodeStatistics(
        sg.make_vec("CliffCircular-v0", autoreset_mode=mode, **CLIFF)
    )
    venv.reset(seed=0)
    episodes = []
    for actions in _actions():
        *_, infos = venv.step(actions)
        if "episode" in infos:
            for i in np.flatnonzero(infos["_episode"]):
                r, length = infos["episode"]["r"][i], infos["episode"]["l"][i]
                episodes.append((int(i), float(r), int(length)))
    return episodes


@pytest.mark.parametrize("mode", sg.AUTORESET_MODES, ids=lambda m: m.value)
def test_record_episode_statistics_exact(mode):
    if mode is SAME and OLD_GYMNASIUM:
        message = (
            "RecordEpisodeStatistics over make_vec(..., autoreset_mode=SAME_STEP): Gymnasium "
            f"{gym.__version__}'s RecordEpisodeStatistics assumes NEXT_STEP: it would drop the "
            "first step of every episode after the first (fixed in Gymnasium 1.4); use "
            "make_vec(..., autoreset_mode='NextStep'), the default"
        )
        with pytest.raises(ValueError, match=re.escape(message)):
            _recorded(mode)
        return
    expected = _hand_rolled(mode)
    assert len(expected) >= 3 * CLIFF["num_envs"]  # several episodes per env
    assert {length for _, _, length in expected} > {1, 6}  # falls at once, and time limits
    assert _recorded(mode) == expected


OBSERVATION_WRAPPERS = {
    "NormalizeObservation": lambda env: wrappers.NormalizeObservation(env),
    "FlattenObservation": lambda env: wrappers.FlattenObservation(env),
    "DtypeObservation": lambda env: wrappers.DtypeObservation(env, np.uint8),
    "TransformObservation": lambda env: wrappers.TransformObservation(env, lambda obs: 2 * obs),
}


@pytest.mark.parametrize("name", OBSERVATION_WRAPPERS)
def test_observation_wrappers(name):
    wrapped = OBSERVATION_WRAPPERS[name](sg.make_vec("CliffCircular-v0", **CLIFF))
    bare = sg.make_vec("CliffCircular-v0", **CLIFF)
    obs, _ = wrapped.reset(seed=0)
    raw, _ = bare.reset(seed=0)
    for actions in _actions()[:8]:
        obs, *_ = wrapped.step(actions)
        raw, *_ = bare.step(actions)
    assert obs.shape == raw.shape == (8, 25)
    if name == "DtypeObservation":
        assert obs.dtype == np.uint8 and np.array_equal(obs, raw)
    elif name == "TransformObservation":
        np.testing.assert_array_equal(obs, 2 * raw)
    elif name == "FlattenObservation":
        np.testing.assert_array_equal(obs, raw)
    else:  # normalized with the running statistics
        assert obs.dtype == np.float32 and not np.array_equal(obs, raw)
    if OLD_GYMNASIUM:
        message = (
            f"{type(wrapped).__name__} over make_vec(..., autoreset_mode=SAME_STEP): Gymnasium "
            f"{gym.__version__}'s {type(wrapped).__name__} accepts NEXT_STEP (or DISABLED) only"
        )
        with pytest.raises(ValueError, match=re.escape(message)):
            OBSERVATION_WRAPPERS[name](
                sg.make_vec("CliffCircular-v0", autoreset_mode=SAME, **CLIFF)
            )


def test_async_vector_env_fork_refused():
    message = (
        "AsyncVectorEnv with the 'fork' context would run JAX in forked processes, whose "
        "runtime does not survive fork() (it aborts in a mutex); use "
        "gymnasium.vector.AsyncVectorEnv(..., context='spawn') (or 'forkserver'), or "
        "synjax.gymnasium.make_vec"
    )
    for context in (None, "fork"):  # None: the platform's default, fork on Linux
        with pytest.raises(RuntimeError, match=re.escape(message)):
            gym.vector.AsyncVectorEnv([lambda: sg.make("CliffCircular-v0")] * 2, context=context)


def test_without_import_and_in_a_forked_child():
    """In a fresh process: Gymnasium's module-prefixed id makes the env without importing
    synjax first; then a child forked from that process (JAX running) is refused an env."""
    script = textwrap.dedent("""
        import multiprocessing
        import gymnasium as gym

        env = gym.make("synjax.gymnasium:synjax/CliffCircular-v0")
        print(type(env.unwrapped).__name__, env.spec.max_episode_steps, env.reset(seed=0)[0].shape)
        venv = gym.make_vec("synjax.gymnasium:synjax/CliffCircular-v0", num_envs=3,
                            vectorization_mode="vector_entry_point")
        print(type(venv).__name__, venv.reset(seed=0)[0].shape)

        def child(queue):
            from synjax import gymnasium as sg
            try:
                sg.make("CliffCircular-v0")
                queue.put("made")
            except RuntimeError as e:
                queue.put(str(e))

        ctx = multiprocessing.get_context("fork")
        queue = ctx.Queue()
        process = ctx.Process(target=child, args=(queue,))
        process.start()
        print(queue.get(timeout=120))
        process.join()
    """)
    run = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, check=True
    )
    out = run.stdout.splitlines()
    assert out[:2] == ["SynjaxEnv 128 (25,)", "SynjaxVectorEnv (3, 25)"]
    assert out[2].startswith(
        "synjax.gymnasium: this process was forked from one running JAX, whose runtime does "
        "not survive fork() (it aborts in a mutex); use gymnasium.vector.AsyncVectorEnv(..., "
        "context='spawn')"
    )
