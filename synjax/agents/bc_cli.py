"""`python -m synjax.agents.bc_cli`: the river pilot's demonstrations and the BC expert fitted
to them (the trainer's settings, `synjax.agents.bc.expert_report`), as one JSON report.

    python -m synjax.agents.bc_cli --env-id River-v0 --obs-mode state
    python -m synjax.agents.bc_cli --env-id River-v0 --obs-mode rgb --img-size 64
"""

from __future__ import annotations

import argparse
import json
import time

import jax

import synjax
from synjax.agents.bc import expert_report
from synjax.data.river_demonstrator import (
    add_demo_arguments,
    generate_river_demonstrations,
    river_demo_stats,
)
from synjax.envs.river.env import LAP_REWARD


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_demo_arguments(ap)
    ap.add_argument("--n-eval", type=int, default=20)
    ap.add_argument("--eval-steps", type=int, default=None, help="default: the env's time limit")
    a = ap.parse_args(argv)
    kw = {"obs_mode": a.obs_mode} | ({"img_size": a.img_size} if a.obs_mode == "rgb" else {})
    env, params = synjax.make(a.env_id, **kw)
    t = time.time()
    demos = generate_river_demonstrations(
        jax.random.PRNGKey(a.seed), env, params, a.n_traj, a.traj_len
    )
    report = {
        "env_id": a.env_id,
        "obs_mode": a.obs_mode,
        "seed": a.seed,
        "demos": river_demo_stats(demos),
    }
    steps = a.eval_steps or int(params.max_steps_in_episode)
    report["bc"] = expert_report(
        demos, env, params, seed=a.seed, n_eval=a.n_eval, eval_steps=steps, full_return=LAP_REWARD
    )
    report["bc"]["eval_steps"] = steps
    report["seconds"] = round(time.time() - t, 1)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
