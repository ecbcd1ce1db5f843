"""How often does the rgb CNN expert fit the scripted demonstrations? One fit per key.

    python experiments/river_rgb_expert_keys.py                # keys 0..7
    python experiments/river_rgb_expert_keys.py --keys 0 32

The river experiment's `rgb` expert is `PolicyNet((32, 32))` on the CNN torso (its tanh head
layer-normalised), trained for the paper's 50 epochs on the scripted pilot's 50 x 50
demonstrations (64 x 64 frames), as `synjax.agents.bc.fit_expert` trains it. For each
`jax.random.PRNGKey(k)` this fits it once and prints a markdown row: its strict accuracy (all four
keys right), its final NLL, its accuracy per key, the share of each key's most frequent action in
the demonstrations (a fit whose per-key accuracies equal those shares predicts the majority action
whatever it sees), and how much its logits vary over the demonstration frames at init and after
the fit (standard deviation over frames, mean over logits: 0 after the fit means its output no
longer depends on the frame); then a summary line: the fits that collapsed so (a spread after the
fit below `COLLAPSED_SPREAD`) and the others' accuracies. The keys are not the training lanes'
keys: this measures how often a fit collapses, not which seed's did.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

# A fit whose logits vary less than this over the demonstration frames (standard deviation over
# frames, mean over logits) no longer depends on the frame: 0.0000 for the collapsed fits, above
# 1 for the others.
COLLAPSED_SPREAD = 0.001


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--keys",
        type=int,
        nargs=2,
        default=[0, 8],
        metavar=("FIRST", "END"),
        help="fit with PRNGKey(k) for k in range(FIRST, END)",
    )
    ap.add_argument("--demo-seed", type=int, default=0, help="the experiment's config.seed")
    args = ap.parse_args(argv)
    if not 0 <= args.keys[0] < args.keys[1]:
        ap.error(f"--keys {args.keys[0]} {args.keys[1]}: expected 0 <= FIRST < END")
    # JAX and synjax after the arguments, so that a mistake in them is told at once.
    import jax
    import jax.numpy as jnp

    from synjax.agents import bc
    from synjax.agents.config import TrainConfig
    from synjax.agents.networks import apply_rows
    from synjax.agents.synergy import load_demos_for

    config = TrainConfig(
        env_id="River-v0",
        env_kwargs=("obs_mode=rgb",),
        n_demo_episodes=50,
        torso="cnn",
        seed=args.demo_seed,
    )  # the experiment's demonstrations
    env, params = config.make_env()
    demos, frames, _ = load_demos_for(config, env, params)
    act = np.asarray(demos.act).reshape(demos.n_steps, -1)
    majority = [np.bincount(act[:, j]).max() / len(act) for j in range(act.shape[1])]
    print(
        f"{demos.n_steps} demonstration rows; majority action's share per key: "
        + ", ".join(f"{m:.3f}" for m in majority)
    )
    frames = jnp.asarray(frames)
    collapsed, accuracies = [], []
    print(
        "\n| key | accuracy | NLL | accuracy per key | logit spread, init -> fitted | s |\n"
        "|---|---|---|---|---|---|"
    )
    for k in range(*args.keys):
        t0 = time.perf_counter()
        net, p0, _ = bc.fit_expert(demos, env, params, jax.random.PRNGKey(k), epochs=0)
        net, p, m = bc.fit_expert(demos, env, params, jax.random.PRNGKey(k))
        per_key = bc.action_match(net, p, frames, demos.act).mean(0)
        spread = [float(apply_rows(net, q, frames).std(0).mean()) for q in (p0, p)]
        print(
            f"| {k} | {m['bc_accuracy']:.3f} | {m['bc_nll']:.3f} | "
            f"{', '.join(f'{x:.3f}' for x in per_key)} | {spread[0]:.4f} -> {spread[1]:.4f} | "
            f"{time.perf_counter() - t0:.0f} |",
            flush=True,
        )
        if spread[1] < COLLAPSED_SPREAD:
            collapsed.append(k)
        else:
            accuracies.append(m["bc_accuracy"])
    fitted = f": accuracy {min(accuracies):.3f}-{max(accuracies):.3f}" if accuracies else ""
    print(
        f"\n{len(range(*args.keys))} fits; collapsed (logit spread after the fit below "
        f"{COLLAPSED_SPREAD}): {len(collapsed)} {collapsed}; the others{fitted}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
