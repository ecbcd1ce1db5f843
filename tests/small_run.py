"""The suite's small PPO+DynamicBC run, in one place: tests/test_runner.py's reference run (in
the test process) and tests/test_distributed.py's run over two processes are this config, so the
test session's compilation cache compiles its programs once for both. And its smallest PPO run
(`TINY`), which tests/test_run_safety.py and tests/test_loggers.py share the same way."""

from __future__ import annotations

import json

from synjax.agents.config import TrainConfig

SMALL = dict(
    env_id="CliffCircular-v0",
    method="ppo_dynamic_bc",
    total_steps=6 * 512,
    n_envs=8,
    rollout_steps=512,
    minibatch_size=128,
    update_epochs=2,
    n_seeds=2,
    eval_interval=1024,
    n_eval_episodes=4,
    n_demo_episodes=10,
    bc_init_epochs=2,
    bc_retrain_epochs=2,
    bc_retrain_latest=500,
    dataset_capacity=4000,
    t_reward=-200.0,  # every evaluation trajectory joins the dataset: exercises growth + retrain
    progress=False,
)


# PPO alone (the smallest program: run-directory mechanics do not depend on the method), 4
# updates of 256 steps, 2 seeds, checkpoints after updates 2 and 4.
TINY = dict(
    method="ppo",
    total_steps=1024,
    n_seeds=2,
    n_envs=8,
    rollout_steps=256,
    minibatch_size=128,
    update_epochs=2,
    eval_interval=0,
    chunk_updates=2,
    progress=False,
    devices=1,
)
STEP = 256  # env steps per update
# TINY's longer run: tests/test_interrupts.py's whole run and the run that test_run_safety.py
# extends a finished TINY run to, the one program (the chunk program holds the update count).
LONGER_UPDATES = 12


def small(**kw) -> TrainConfig:
    return TrainConfig(**{**SMALL, **kw})


def reference_config(**kw) -> TrainConfig:
    """The reference run: 6 updates in 3 chunks of 2 (a checkpoint after each), evaluations
    after updates 2, 4 and 6, each growing the dataset and retraining the expert."""
    return small(chunk_updates=2, **kw)


def cli_args(cfg: TrainConfig) -> list[str]:
    """`python -m synjax.train` flags that give `cfg`, every field spelled out."""
    args = []
    for k, v in json.loads(cfg.to_json()).items():
        if v is None:
            continue
        flag = "--" + k.replace("_", "-")
        if isinstance(v, bool):
            args.append(flag if v else "--no-" + k.replace("_", "-"))
        elif isinstance(v, list):
            args += [flag, *map(str, v)]
        else:
            args += [flag, str(v)]
    return args
