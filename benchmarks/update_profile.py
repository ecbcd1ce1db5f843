"""Where a training update spends its time, measured on a run's own checkpoint.

    python benchmarks/update_profile.py RUN_DIR [--updates N] [--repeats 3]

Loads the run's carry (all its seeds, `synjax.runner.load_checkpoint`; a sweep directory's,
every lane of its program, `load_sweep_checkpoint`) and times, each jitted and vmapped over
the lanes as in training (on one XLA device), after one compile-and-run, best of `--repeats`:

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

    from synjax.runner import load_checkpoint, load_sweep_checkpoint, program_inputs

    if (Path(args.run_dir) / "sweep.json").is_file():
        configs, carry, updates = load_sweep_checkpoint(args.run_dir, args.updates)
    else:
        config, carry, updates = load_checkpoint(args.run_dir, args.updates)
        configs = {config.method: config}
    # step keys below, not the run's seed keys
    trainer, _, hp, lanes = program_inputs(configs, n_padded=len(carry.update))
    config = lanes.configs[0]
    n = lanes.n_real
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    # The env params (a bank's rasters) are arguments, as in training, not compiled constants.
    env_params = trainer.env_params
    on = trainer.with_env_params
    rollout = jax.jit(
        lambda e, c, k: jax.vmap(lambda c, k: on(e).ppo.rollout(c.ppo, k)[1].reward.sum())(c, k)
    )
    update = jax.jit(
        lambda e, c, h, k: jax.vmap(lambda c, h, k: on(e)._ppo_update(c, h, k)[1])(c, h, k)
    )
    evaluate = jax.jit(lambda e, c, h, k: on(e)._evaluate(c, h, k, None)[1])  # one pool
    uses_ppo = trainer.lanes.any("ppo_updates")
    t_roll = best_of(rollout, (env_params, carry, keys), args.repeats)[0] if uses_ppo else 0.0
    t_update = best_of(update, (env_params, carry, hp, keys), args.repeats)[0] if uses_ppo else 0.0
    t_eval = best_of(evaluate, (env_params, carry, hp, keys), args.repeats)[0]
    per_interval = config.eval_interval / config.rollout_steps
    interval = per_interval * t_update + t_eval
    env_steps = n * config.rollout_steps
    res = {
        "run_dir": str(Path(args.run_dir)),
        "env_id": config.env_id,
        "env_kwargs": config.env_kwargs,
        "methods": [c.method for c in configs.values()],
        "n_lanes": n,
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
        f"{config.env_id} {' '.join(config.env_kwargs)} {', '.join(configs)}, {n} lanes, "
        f"checkpoint after {updates} updates, {jax.devices()[0].platform}:"
    )
    if uses_ppo:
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
