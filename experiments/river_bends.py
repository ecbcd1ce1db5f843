"""How tight the rivers bend, and where a policy's episodes end: the hand-made rivers
(River-v0, River-heldout-v0, the Unity export) against generated families, and, with
`--policy`, where on one river each greedy episode that does not lap ends, beside the
tightest bend and narrowest width of that reach (docs/generalization.md, "Why the hand-made
rivers fall short").

    python experiments/river_bends.py                                  # the default family
    python experiments/river_bends.py --generator '{"width_m": [4, 9]}'   # and another one
    python experiments/river_bends.py --policy DIR --env-id River-heldout-v0 --env-kwargs obs_mode=state
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import synjax
import synjax.envs.river as river_package
from synjax.envs.river.bank import generator_config
from synjax.envs.river.env import EVENT_NAMES
from synjax.envs.river.generate import generate_river
from synjax.envs.river.geometry import River, bend_radii, load_river
from synjax.evaluate import LAP_TOLERANCE
from synjax.registry import env_row, parse_env_options

UNITY_RIVER = "../shared/data/river_spline_train.json"  # from the repository's root
SHIPPED = Path(river_package.__file__).resolve().parent / "rivers"
HAND_MADE = {
    "River-v0": SHIPPED / "default.json",
    "River-heldout-v0": SHIPPED / "heldout.json",
    "Unity export": Path(UNITY_RIVER),
}


def bend_stats(river: River) -> dict[str, float]:
    """The centreline's tightest bend radius (m), its 2nd percentile, the shares of its
    points bending tighter than 10 and 15 m, its widths (m) and length (m)."""
    radii = bend_radii(river.points)
    return {
        "tightest_m": float(np.nanmin(radii)),
        "p2_m": float(np.nanpercentile(radii, 2)),
        "under_10m": float(np.mean(radii < 10)),
        "under_15m": float(np.mean(radii < 15)),
        "width_min_m": float(river.widths.min()),
        "width_max_m": float(river.widths.max()),
        "length_m": float(river.arclength[-1]),
    }


def family_rows(generators: dict[str, dict | None], n_seeds: int) -> list[tuple[str, dict]]:
    """One row per hand-made river (where its file is there) and per family: the median and
    10th-90th percentile of `bend_stats` over the family's training seeds 0 .. n_seeds - 1."""
    rows = [(name, bend_stats(load_river(p))) for name, p in HAND_MADE.items() if p.is_file()]
    for name, fields in generators.items():
        config = generator_config(fields)
        stats = [bend_stats(generate_river(seed, config)) for seed in range(n_seeds)]
        rows.append(
            (
                f"{name} ({n_seeds} rivers: median, 10th-90th percentile)",
                {
                    k: [float(np.percentile([s[k] for s in stats], q)) for q in (50, 10, 90)]
                    for k in stats[0]
                },
            )
        )
    return rows


def _cell(v, share: bool) -> str:
    f = (lambda x: f"{100 * x:.0f}%") if share else (lambda x: f"{x:.1f}")
    return f(v) if not isinstance(v, list) else f"{f(v[0])} ({f(v[1])}-{f(v[2])})"


def family_table(rows: list[tuple[str, dict]]) -> str:
    head = "| river | tightest bend (m) | 2nd pct bend (m) | under 10 m | under 15 m | widths (m) | length (m) |"
    lines = [head, "|---|---:|---:|---:|---:|---:|---:|"]
    for name, s in rows:
        widths = f"{_cell(s['width_min_m'], False)} to {_cell(s['width_max_m'], False)}"
        lines.append(
            f"| {name} | {_cell(s['tightest_m'], False)} | {_cell(s['p2_m'], False)} | "
            f"{_cell(s['under_10m'], True)} | {_cell(s['under_15m'], True)} | {widths} | "
            f"{_cell(s['length_m'], False)} |"
        )
    return "\n".join(lines)


def episode_ends(
    policy: str, env_id: str, env_kwargs: dict, episodes: int, max_steps: int, seed: int
):
    """`(river, returns (E,), end positions (E, 2), events (E,))`: `episodes` greedy episodes
    of the policy folder or run directory `policy` on a one-river env, each from its own reset
    to its end or `max_steps`; an end position is the drone's (x, z) at its episode's last
    step, its event why that step ended it (`EVENT_NAMES`; 0: `max_steps` did)."""
    env, params = synjax.make(env_id, **env_kwargs)
    river = getattr(env, "river", None) or getattr(getattr(env, "inner", None), "river", None)
    if river is None:
        raise ValueError(f"--env-id {env_id}: expected a one-river env (not a bank)")
    act = synjax.load_policy(policy)

    def play(key):
        k_reset, k_steps = jax.random.split(key)
        obs, state = env.reset(k_reset, params)

        def step(carry, k):
            obs, state, done, last, ret, why = carry
            obs2, state2, reward, ended, info = env.step_env(k, state, act(obs), params)
            kept = lambda new, old: jax.tree.map(lambda n, o: jnp.where(done, o, n), new, old)  # noqa: E731
            pos = jnp.where(done, last, state.pos)
            ret = ret + jnp.where(done, 0.0, reward)
            why = jnp.where(done, why, info["event"])
            return (kept(obs2, obs), kept(state2, state), done | ended, pos, ret, why), None

        init = (obs, state, jnp.bool_(False), state.pos, jnp.float32(0.0), jnp.int32(0))
        (*_, last, ret, why), _ = jax.lax.scan(step, init, jax.random.split(k_steps, max_steps))
        return last, ret, why

    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    last, ret, why = jax.jit(jax.vmap(play))(keys)
    return river, np.asarray(ret), np.asarray(last), np.asarray(why)


def ends_table(
    river: River,
    returns: np.ndarray,
    ends: np.ndarray,
    events: np.ndarray,
    full: float,
    reaches: int,
) -> str:
    """Episodes that did not lap (as `synjax.evaluate` counts laps), by the reach of the river
    nearest their end, beside the reach's tightest bend, narrowest width, bridges and
    tributary mouths."""
    radii = bend_radii(river.points)
    xz = river.points[:, [0, 2]]
    failed = returns < full - LAP_TOLERANCE
    nearest = np.array([np.argmin(((xz - p) ** 2).sum(1)) for p in ends[failed]], dtype=int)
    edges = np.linspace(0.0, river.arclength[-1], reaches + 1)
    at = np.clip(np.searchsorted(edges, river.arclength[nearest], side="right") - 1, 0, reaches - 1)
    s = river.arclength
    features = [(s[b.index], "bridge") for b in river.bridges] + [
        (s[np.argmin(((xz - t[0, [0, 2]]) ** 2).sum(1))], "tributary mouth")
        for t in river.tributaries
    ]
    lines = [
        f"{failed.sum()} of {len(returns)} episodes did not lap (mean return {returns.mean():.2f})",
        "",
        "| reach (m along the centreline) | episodes ending there | tightest bend (m) | "
        "narrowest (m) | in it | why they ended |",
        "|---|---:|---:|---:|---|---|",
    ]
    for i in range(reaches):
        inside = (s >= edges[i]) & (s < edges[i + 1])
        there = ", ".join(
            f"{what} at {at_s:.0f} m"
            for at_s, what in sorted(features)
            if edges[i] <= at_s < edges[i + 1]
        )
        lines.append(
            f"| {edges[i]:.0f} to {edges[i + 1]:.0f} | {(at == i).sum()} | "
            f"{np.nanmin(radii[inside]):.1f} | {river.widths[inside].min():.1f} | {there} | "
            f"{_why(events[failed][at == i])} |"
        )
    return "\n".join(lines)


def _why(events: np.ndarray) -> str:
    names, counts = np.unique(events, return_counts=True)
    return ", ".join(
        f"{EVENT_NAMES[e] if e else 'max_steps'} {c}" for e, c in zip(names, counts, strict=True)
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--generator", default=None, metavar="JSON", help="another family's GeneratorConfig fields"
    )
    p.add_argument("--seeds", type=int, default=100, help="rivers per family")
    p.add_argument("--policy", default=None, help="a policy folder or run directory")
    p.add_argument("--env-id", default="River-heldout-v0")
    p.add_argument("--env-kwargs", nargs="*", default=[])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--max-steps", type=int, default=1000)
    p.add_argument("--reaches", type=int, default=19)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    try:
        if a.policy is None:
            families = {"default family": None}
            if a.generator is not None:
                families["--generator family"] = json.loads(a.generator)
            print(family_table(family_rows(families, a.seeds)))
            return 0
        kwargs = parse_env_options(a.env_kwargs)
        river, returns, ends, events = episode_ends(
            a.policy, a.env_id, kwargs, a.episodes, a.max_steps, a.seed
        )
        print(f"{a.policy} on {a.env_id} {' '.join(a.env_kwargs)}, {a.episodes} greedy episodes:")
        full = env_row(a.env_id).full_return
        print(ends_table(river, returns, ends, events, full, a.reaches))
    except (ValueError, json.JSONDecodeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
