"""Where a training update spends its time, measured on a run's own checkpoint.

    python benchmarks/update_profile.py RUN_DIR [--updates N] [--repeats 3]

Loads the run's carry (all its seeds, `synjax.runner.load_checkpoint`) and times, each jitted
and vmapped over the seeds as in training, after one compile-and-run, best of `--repeats`:

* the rollout alone (`n_steps` steps of `n_envs` envs: env step, render and encoder in the
  camera modes, the policy's forward pass),
* one whole PPO update (rollout + BC targets + GAE + `update_epochs` epochs of minibatches);
  the epochs' share is the difference,
* one evaluation (`n_eval_episodes` episodes of the agent and/or expert, until the last ends;
  with ppo_dynamic_bc also the dataset growth and expert retraining), from the checkpoint's
  policy, so its episode lengths are those of a trained agent.

Then the time of one `eval_interval` of training: updates per interval x update + evaluation.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def best_of(fn, args, repeats: int):
    """`(seconds, output)`: the best of `repeats` timed calls of `fn(*args)` after a compile
    and run, and the last call's output."""
    import jax

    out = jax.block_until_ready(fn(*args))  # compile
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return min(times), out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--updates", type=int, default=None, help="checkpoint (default: latest)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", default=None, help="also write the figures here")
    args = p.parse_args(argv)

    import jax

    from synjax.runner import load_checkpoint, trainer_inputs

    config, carry, updates = load_checkpoint(args.run_dir, args.updates)
    trainer, _, hp = trainer_inputs(config)  # step keys below, not the run's seed keys
    n = config.n_seeds
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    rollout = jax.jit(jax.vmap(lambda c, k: trainer.ppo.rollout(c.ppo, k)[1].reward.sum()))
    update = jax.jit(jax.vmap(lambda c, h, k: trainer._ppo_update(c, h, k)[1]))
    evaluate = jax.jit(lambda c, h, k: trainer._evaluate(c, h, k, None)[1])  # one pool

    t_roll = best_of(rollout, (carry, keys), args.repeats)[0] if config.uses_ppo else 0.0
    t_update = best_of(update, (carry, hp, keys), args.repeats)[0] if config.uses_ppo else 0.0
    t_eval = best_of(evaluate, (carry, hp, keys), args.repeats)[0]
    per_interval = config.eval_interval / config.rollout_steps
    interval = per_interval * t_update + t_eval
    env_steps = n * config.rollout_steps
    res = {
        "run_dir": str(Path(args.run_dir)),
        "env_id": config.env_id,
        "env_kwargs": config.env_kwargs,
        "method": config.method,
        "n_seeds": n,
        "checkpoint_updates": updates,
        "rollout_s": t_roll,
        "epochs_s": t_update - t_roll,
        "update_s": t_update,
        "evaluation_s": t_eval,
        "updates_per_eval_interval": per_interval,
        "eval_interval_s": interval,
        "devices": [str(d) for d in jax.devices()],
    }
    print(
        f"{config.env_id} {' '.join(config.env_kwargs)} {config.method}, {n} seeds, "
        f"checkpoint after {updates} updates, {jax.devices()[0].platform}:"
    )
    if config.uses_ppo:
        print(
            f"  rollout ({env_steps:,} env steps):   {t_roll:7.2f} s  ({env_steps / t_roll:,.0f} env steps/s)"
        )
        print(f"  PPO epochs ({config.update_epochs}):           {t_update - t_roll:7.2f} s")
        print(f"  one update:               {t_update:7.2f} s")
    print(f"  one evaluation:           {t_eval:7.2f} s")
    print(
        f"  one eval interval ({per_interval:.2f} updates + 1 evaluation): {interval:.1f} s, of which "
        f"rollouts {per_interval * t_roll / interval:.0%}, epochs "
        f"{per_interval * (t_update - t_roll) / interval:.0%}, evaluation {t_eval / interval:.0%}"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
