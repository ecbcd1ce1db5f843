"""How much of an evaluation is spent on episodes that already ended, with and without slots.

    python benchmarks/evaluation_slots.py                       # CliffCircular and River (state)
    python benchmarks/evaluation_slots.py --env-id River-v0 --obs-mode rgb --img-size 64

The policy is a BC expert fitted to the env's demonstrations (the human file on CliffCircular,
the scripted pilot's 50 x 50 on the river; `synjax.agents.bc.fit_expert`), evaluated as the
trainer does: `--episodes` (20) episodes of at most `--max-steps` steps, greedy and sampled,
over `--repeats` keys. For each: the env steps the evaluation computes (`evaluate`: every
episode's env until the longest episode ends; slots: `evaluate_pool`'s slots, each taking the
next unplayed episode when its own ends, until the last episode ends), the steps that belong to
an episode, and the wall time of the compiled evaluation, side by side in one run (`--per-slot`
episodes per slot for the slotted one).
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env-id", default=None, help="default: both CliffCircular-v0 and River-v0")
    ap.add_argument("--obs-mode", default="state", help="River only")
    ap.add_argument("--img-size", type=int, default=64, help="River rgb only")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--per-slot", type=int, default=5)
    ap.add_argument(
        "--max-steps",
        type=int,
        default=0,
        help="0: the trainer's (500 River, the env's limit else)",
    )
    ap.add_argument("--repeats", type=int, default=10)
    a = ap.parse_args(argv)

    from synjax.agents.bc import fit_expert
    from synjax.agents.config import TrainConfig
    from synjax.agents.synergy import load_demos_for

    print(
        f"{'env':28} {'mode':7} {'evaluation':10} {'computed':>9} {'in episodes':>11} {'wasted':>7} "
        f"{'ms per evaluation':>17}"
    )
    for env_id in [a.env_id] if a.env_id else ["CliffCircular-v0", "River-v0"]:
        river = env_id.startswith("River")
        kw = (
            ("obs_mode=" + a.obs_mode,)
            + ((f"img_size={a.img_size}",) if a.obs_mode == "rgb" else ())
            if river
            else ()
        )
        config = TrainConfig(
            env_id=env_id,
            env_kwargs=kw,
            n_demo_episodes=50,
            torso="cnn" if a.obs_mode == "rgb" and river else "mlp",
        )
        env, params = config.make_env()
        demos, _, _ = load_demos_for(config, env, params)
        net, weights, _ = fit_expert(demos, env, params, jax.random.PRNGKey(0), config=config)
        max_steps = a.max_steps or (500 if river else int(params.max_steps_in_episode))
        label = f"{env_id} {a.obs_mode}" if river else env_id
        for greedy in (True, False):
            for per_slot in (1, a.per_slot):
                row = measure(
                    env,
                    params,
                    net,
                    weights,
                    n=a.episodes,
                    per_slot=per_slot,
                    max_steps=max_steps,
                    greedy=greedy,
                    repeats=a.repeats,
                )
                name = "evaluate" if per_slot == 1 else f"{a.episodes // per_slot} x {per_slot}"
                print(
                    f"{label:28} {'greedy' if greedy else 'sampled':7} {name:10} "
                    f"{row['computed']:9.0f} {row['useful']:11.0f} {row['wasted']:7.0%} "
                    f"{row['ms']:17.1f}",
                    flush=True,
                )


def measure(
    env, params, net, weights, *, n: int, per_slot: int, max_steps: int, greedy: bool, repeats: int
) -> dict[str, float]:
    """Mean env steps computed and in episodes per evaluation, and its wall time (ms)."""
    from synjax.agents.evaluation import evaluate

    ev = jax.jit(
        lambda k: evaluate(
            k,
            lambda o: net.apply(weights, o),
            env,
            params,
            n_episodes=n,
            max_steps=max_steps,
            action_spec=net.action_spec,
            greedy=greedy,
            episodes_per_slot=per_slot,
        )
    )
    jax.block_until_ready(ev(jax.random.PRNGKey(0)))  # compile
    computed = useful = 0
    t = time.perf_counter()
    for r in range(repeats):
        res = jax.block_until_ready(ev(jax.random.PRNGKey(r + 1)))
        useful += np.asarray(res.lengths).sum()
        # every env (evaluate) or slot (the pool's n / per_slot) at every step of the loop
        computed += (n // per_slot) * int(res.iterations)
    ms = 1000 * (time.perf_counter() - t) / repeats
    return {
        "computed": computed / repeats,
        "useful": useful / repeats,
        "wasted": 1 - useful / computed,
        "ms": ms,
    }


if __name__ == "__main__":
    main()
