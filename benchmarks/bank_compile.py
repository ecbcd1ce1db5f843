"""What a river bank costs the trainer's compile: the trainer closes over the env params, so a
bank's arrays are constants of its program. Lowers and compiles `jax.jit(trainer.train)` (PPO,
3 seeds, 10 updates with evaluations) on banks of each size, one process per size.

    python benchmarks/bank_compile.py                      # state banks of 3 and 100 rivers
    python benchmarks/bank_compile.py --rivers 3 --obs rgb  # one rgb bank
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def measure(n_rivers: int, obs: str) -> dict:
    """Lower and compile the program for a bank of `n_rivers` in this process."""
    import jax

    import synjax
    from synjax.agents import TrainConfig, make_train

    config = TrainConfig(
        env_id="River-procgen-v0",
        env_kwargs=(f"obs_mode={obs}", f"n_rivers={n_rivers}", "split=train"),
        method="ppo",
        n_seeds=3,
        total_steps=10 * 1024,
        eval_interval=5_000,
        eval_max_steps=500,
        eval_episodes_per_slot=10,
        torso="cnn" if obs == "rgb" else "mlp",
    )
    env, params = synjax.make(config.env_id, **config.env_options())
    param_bytes = sum(x.nbytes for x in jax.tree.leaves(params) if hasattr(x, "nbytes"))
    keys = jax.random.split(jax.random.PRNGKey(0), config.n_seeds)
    t0 = time.time()
    lowered = jax.jit(make_train(config, env, params).train).lower(keys)
    t1, c1 = time.time(), cpu_s()
    text_bytes = len(lowered.as_text())
    lowered.compile()
    t2, c2 = time.time(), cpu_s()
    return {
        "rivers": n_rivers,
        "obs": obs,
        "params_MiB": round(param_bytes / 2**20, 1),
        "lower_s": round(t1 - t0, 1),
        "compile_s": round(t2 - t1, 1),
        "compile_cpu_s": round(c2 - c1, 1),
        "stablehlo_MiB": round(text_bytes / 2**20, 1),
        "peak_rss_MiB": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rivers", type=int, nargs="+", default=[3, 100])
    p.add_argument("--obs", choices=("state", "rgb"), default="state")
    p.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # a child's single size
    args = p.parse_args()
    if args.one:
        print(json.dumps(measure(args.rivers[0], args.obs)))
        return 0
    for n in args.rivers:  # a fresh process each: peak RSS and caches are the size's own
        cmd = [sys.executable, __file__, "--one", "--rivers", str(n), "--obs", args.obs]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        print(out.strip().splitlines()[-1], flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
