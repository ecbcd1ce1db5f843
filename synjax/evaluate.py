"""`python -m synjax.evaluate RUN_DIR`: a trained policy's fresh episodes on any env or river.

Prints (and `--json` writes) per env, and per river of a bank with a row over the bank: the
mean, median and 20th-percentile return, the lap rate and the mean length; `--video` writes the
first episode as a GIF. Examples, flags and the rules: docs/evaluation.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import synjax
from synjax.agents.config import TrainConfig
from synjax.agents.evaluation import EvalProtocol, episode_states
from synjax.envs.history import HistoryState, with_history
from synjax.envs.river.render import write_episode_media  # a GIF of any env's frames
from synjax.envs.state_obs import StateObsEnv
from synjax.registry import env_row, resolve
from synjax.runner.policies import POLICIES, WEIGHTS, SavedPolicy, read_policy

LAP_TOLERANCE = 1e-4  # a lap: a return of at least full_return - this (as experiments count)


class OneRiver(StateObsEnv):
    """River `river` (an index, traced or not) of a bank env (`n_rivers`,
    `reset_state_to_river`) alone: every episode starts on it, and steps as in the bank."""

    def __init__(self, bank: Any, river: int | jax.Array):
        super().__init__()
        self.bank, self.river = bank, river

    @property
    def default_params(self) -> Any:
        return self.bank.default_params

    def action_space(self, params: Any = None) -> Any:
        return self.bank.action_space(params)

    def observation_space(self, params: Any) -> Any:
        return self.bank.observation_space(params)

    def transition(self, key, state, action, params):
        return self.bank.transition(key, state, action, params)

    def reset_state(self, key: jax.Array, params: Any = None) -> Any:
        return self.bank.reset_state_to_river(key, params, self.river)

    def get_obs(self, state: Any, params: Any = None, key: Any = None) -> jax.Array:
        return self.bank.get_obs(state, params)

    def is_terminated(self, state: Any, params: Any) -> jax.Array:
        return self.bank.is_terminated(state, params)

    def is_truncated(self, state: Any, params: Any) -> jax.Array:
        return self.bank.is_truncated(state, params)


def river_count(env: Any) -> int:
    """The rivers of a bank env (`n_rivers` and `reset_state_to_river`); 0 for another env."""
    if hasattr(env, "reset_state_to_river") and isinstance(getattr(env, "n_rivers", None), int):
        return env.n_rivers
    return 0


def river_shares(n_episodes: int, n_rivers: int) -> np.ndarray:
    """Episodes per river: `n_episodes` spread evenly, the first `n_episodes % n_rivers` one
    more."""
    if n_episodes < n_rivers:
        raise ValueError(
            f"--episodes {n_episodes}: expected at least one per river of the bank ({n_rivers})"
        )
    return n_episodes // n_rivers + (np.arange(n_rivers) < n_episodes % n_rivers)


def env_options(items: list[str]) -> dict[str, Any]:
    """`KEY=VALUE` items as `synjax.make` options (VALUE read as JSON, else a string), as a
    run's `env_kwargs` are read."""
    return TrainConfig(env_kwargs=tuple(items)).env_options()


def default_env_kwargs(cfg: TrainConfig, env_id: str) -> list[str]:
    """The env options an evaluation on `env_id` takes when none are given: the run's own for
    its own env id, less `randomize` (evaluations see the canonical look); none for another."""
    if env_id != cfg.env_id:
        return []
    return [k for k in cfg.env_kwargs if k.split("=", 1)[0] != "randomize"]


def _stats(returns: np.ndarray, lengths: np.ndarray, full_return: float | None) -> dict:
    laps = None if full_return is None else float(np.mean(returns >= full_return - LAP_TOLERANCE))
    return {
        "episodes": int(len(returns)),
        "mean": float(np.mean(returns)),
        "median": float(np.median(returns)),
        "p20": float(np.percentile(returns, 20)),
        "lap_rate": laps,
        "mean_length": float(np.mean(lengths)),
    }


def _play(
    saved: SavedPolicy, env: Any, env_params: Any, *, n_episodes: int, max_steps: int, greedy: bool
):
    """`(key, params) -> (returns, lengths)` of `n_episodes` episodes: the trainer's
    evaluation pool (`EvalProtocol.play`) with this one policy."""
    protocol = EvalProtocol(
        env=env,
        env_params=env_params,
        n_episodes=n_episodes,
        max_steps=max_steps,
        action_spec=saved.action_spec,
        greedy=greedy,
        episodes_per_slot=1,
    )

    def play(key, params):
        res = protocol.play(key[None], [(saved.apply, jax.tree.map(lambda x: x[None], params))])
        return res.returns[0], res.lengths[0]

    return play


def evaluate_saved(
    saved: SavedPolicy,
    env_id: str | None = None,
    env_kwargs: list[str] | None = None,
    *,
    n_episodes: int = 100,
    seed: int = 0,
    greedy: bool = True,
    max_steps: int | None = None,
) -> dict[str, Any]:
    """`saved`'s `n_episodes` fresh episodes on `env_id` with `env_kwargs` (defaults: the
    run's own env; `env_kwargs` default to the run's only for its own env id, without
    `randomize`: the canonical look unless asked for), each to its end
    or `max_steps` (default: the env's limit). The episodes are `evaluate_pool`'s of key
    `PRNGKey(seed)`; on a bank, river `r`'s are those of `fold_in(PRNGKey(seed), r)`, cut to
    its share (`river_shares`). Returns the report `--json` writes."""
    cfg = saved.config
    env_id = cfg.env_id if env_id is None else env_id
    if env_kwargs is None:
        env_kwargs = default_env_kwargs(cfg, env_id)
    raw, env_params = synjax.make(env_id, **env_options(env_kwargs))
    n_rivers = river_count(raw)
    history = dict(obs_k=cfg.obs_history, action_k=cfg.action_history)
    view = (lambda r: with_history(OneRiver(raw, r), env_params, **history)) if n_rivers else None
    env = view(0) if n_rivers else with_history(raw, env_params, **history)
    saved.check_env(env, env_params, f"{env_id} {' '.join(env_kwargs)}".strip())
    if n_episodes < 1:
        raise ValueError(f"--episodes {n_episodes}: expected at least 1")
    steps = int(env_params.max_steps_in_episode) if max_steps is None else int(max_steps)
    if steps < 1:
        raise ValueError(f"--max-steps {max_steps}: expected at least 1")
    key = jax.random.PRNGKey(seed)
    row = env_row(env_id)
    full = row.full_return
    rows, rivers = [], None
    if n_rivers:
        shares = river_shares(n_episodes, n_rivers)
        per_river = int(shares.max())

        # One program, called river by river: the index is traced, but not vmapped (the
        # pool's restarts, `where_any`, take no batched value from a closure).
        @jax.jit
        def river(r, params, env_params):
            play = _play(
                saved, view(r), env_params, n_episodes=per_river, max_steps=steps, greedy=greedy
            )
            return play(jax.random.fold_in(key, r), params)

        played = [river(jnp.int32(r), saved.params, env_params) for r in range(n_rivers)]
        rets, lens = (np.stack([np.asarray(x[i]) for x in played]) for i in (0, 1))
        names = getattr(raw, "names", None) or [str(r) for r in range(n_rivers)]
        for r in range(n_rivers):
            label = f"river {r} ({names[r]})"
            rows.append(
                {
                    "env": label,
                    "river": r,
                    **_stats(rets[r, : shares[r]], lens[r, : shares[r]], full),
                }
            )
        returns = np.concatenate([rets[r, : shares[r]] for r in range(n_rivers)])
        lengths = np.concatenate([lens[r, : shares[r]] for r in range(n_rivers)])
        rivers = np.repeat(np.arange(n_rivers), shares).tolist()
        rows.append(
            {
                "env": f"{env_id} ({n_rivers} rivers)",
                "river": None,
                **_stats(returns, lengths, full),
            }
        )
    else:

        @jax.jit  # the env's params as arguments: a bank's arrays are no program constants
        def one_env(params, env_params):
            play = _play(
                saved, env, env_params, n_episodes=n_episodes, max_steps=steps, greedy=greedy
            )
            return play(key, params)

        returns, lengths = (np.asarray(x) for x in one_env(saved.params, env_params))
        rows.append({"env": env_id, "river": None, **_stats(returns, lengths, full)})
    return {
        "policy": {
            "source": str(saved.source),
            "config": saved.name or None,
            "method": cfg.method,
            "policy": saved.policy,
            "weights": saved.weights,
            "seed_index": saved.seed,
            "updates": saved.updates,
            "best_eval_during_training": None if np.isnan(saved.best_return) else saved.best_return,
        },
        "env": {"env_id": env_id, "env_kwargs": list(env_kwargs), "n_rivers": n_rivers or None},
        "episodes": n_episodes,
        "max_steps": steps,
        "mode": "greedy" if greedy else "sampled",
        "seed": seed,
        "full_return": full,
        "rows": rows,
        "returns": np.asarray(returns).tolist(),
        "lengths": np.asarray(lengths).tolist(),
        "rivers": rivers,
    }


def format_table(report: dict[str, Any]) -> str:
    """The report as lines a person reads: the policy, the env and one row per env / river."""
    full = report["full_return"]
    lap = f"a lap: a return of at least {full:g}" if full is not None else "no lap defined"
    p = report["policy"]
    where = p["source"] + (f" [{p['config']}]" if p["config"] else "")
    best = p["best_eval_during_training"]
    head = [
        f"policy: {where}: {p['method']} {p['policy']}, seed {p['seed_index']}, {p['weights']} "
        f"weights (checkpoint after {p['updates']} updates"
        + ("" if best is None else f", best evaluation during training {best:.2f}")
        + ")",
        f"env: {report['env']['env_id']} {' '.join(report['env']['env_kwargs'])}".rstrip()
        + f"; {report['episodes']} {report['mode']} episodes of at most {report['max_steps']} "
        f"steps, seed {report['seed']} ({lap})",
    ]
    width = max(12, *(len(r["env"]) for r in report["rows"]))
    cols = f"{'episodes':>8} {'mean':>8} {'median':>8} {'p20':>8} {'laps':>7} {'length':>8}"
    lines = [*head, "", f"{'env':<{width}} {cols}"]
    for r in report["rows"]:
        laps = "-" if r["lap_rate"] is None else f"{100 * r['lap_rate']:.1f}%"
        lines.append(
            f"{r['env']:<{width}} {r['episodes']:>8} {r['mean']:>8.2f} {r['median']:>8.2f} "
            f"{r['p20']:>8.2f} {laps:>7} {r['mean_length']:>8.1f}"
        )
    return "\n".join(lines)


def _inner_state(state: Any) -> Any:
    while isinstance(state, HistoryState):
        state = state.inner
    return state


def write_video(
    saved: SavedPolicy, report: dict[str, Any], path: str | os.PathLike, fps: int = 10
) -> int:
    """The report's first episode (on a bank: river 0's) played again and written to `path`
    as a GIF, each state drawn by the env's frame function (`EnvRow.frame`); its frame count.
    Written whole or not at all (a temporary file, then a rename)."""
    env_id, env_kwargs = report["env"]["env_id"], report["env"]["env_kwargs"]
    row = env_row(env_id)
    raw, env_params = synjax.make(env_id, **env_options(env_kwargs))
    frame = None if row.frame is None else resolve(row.frame)(raw, env_params)
    if frame is None:
        raise ValueError(f"--video: {env_id} has no frame function to draw its states")
    cfg, n_rivers = saved.config, report["env"]["n_rivers"] or 0
    inner = OneRiver(raw, 0) if n_rivers else raw
    env = with_history(inner, env_params, obs_k=cfg.obs_history, action_k=cfg.action_history)
    key = jax.random.PRNGKey(report["seed"])
    per_river = (
        int(river_shares(report["episodes"], n_rivers).max()) if n_rivers else report["episodes"]
    )
    states, length, _ = jax.jit(
        lambda k, p, env_params: episode_states(
            jax.random.fold_in(k, 0) if n_rivers else k,
            saved.apply,
            p,
            env,
            env_params,
            n_episodes=per_river,
            episode=0,
            max_steps=report["max_steps"],
            action_spec=saved.action_spec,
            greedy=report["mode"] == "greedy",
        )
    )(key, saved.params, env_params)
    states = _inner_state(states)
    frames = [
        np.asarray(frame(jax.tree.map(lambda x, t=t: x[t], states))) for t in range(int(length) + 1)
    ]
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.gif")
    try:
        write_episode_media(np.stack(frames), gif_path=tmp, fps=fps)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return len(frames)


def _write_json(path: Path, report: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(json.dumps(report, indent=1))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m synjax.evaluate", description=__doc__.split("\n\n")[0]
    )
    p.add_argument(
        "run_dir",
        metavar="RUN_DIR",
        help="a run directory, an experiment's results folder, or a policy folder (save_policy)",
    )
    p.add_argument(
        "--config", default=None, help="the configuration of a sweep (an experiment's method)"
    )
    p.add_argument(
        "--weights",
        choices=WEIGHTS,
        default=None,
        help="the best evaluated (default) or the final weights",
    )
    p.add_argument(
        "--policy",
        choices=POLICIES,
        default=None,
        help="the PPO agent (default) or the BC expert",
    )
    p.add_argument(
        "--seed-index",
        default=None,
        help="which of the run's seeds: an index, or 'best' (default), the seed whose best "
        "evaluation during training was highest",
    )
    p.add_argument(
        "--updates",
        type=int,
        default=None,
        help="the checkpoint after this many updates (default: the newest)",
    )
    p.add_argument("--env-id", default=None, help="default: the run's own")
    p.add_argument(
        "--env-kwargs",
        nargs="*",
        default=None,
        metavar="KEY=VALUE",
        help="options for synjax.make (default: the run's own, for its own env id only)",
    )
    p.add_argument(
        "--episodes", type=int, default=100, help="in all; a bank's spread over its rivers"
    )
    p.add_argument(
        "--sampled", action="store_true", help="sample actions (default: the most likely)"
    )
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="steps per episode at most (default: the env's limit)",
    )
    p.add_argument("--seed", type=int, default=0, help="the evaluation's random seed")
    p.add_argument("--json", default=None, metavar="OUT", help="write the report here")
    p.add_argument("--video", default=None, metavar="OUT.gif", help="the first episode as a GIF")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    for flag, out in (("--json", args.json), ("--video", args.video)):
        if out is not None and not Path(out).parent.is_dir():
            print(f"error: {flag} {out}: no such directory {Path(out).parent}", file=sys.stderr)
            return 2
    seed_index = args.seed_index
    if seed_index is not None and seed_index.lstrip("-").isdigit():
        seed_index = int(seed_index)
    try:
        saved = read_policy(
            args.run_dir,
            weights=args.weights,
            policy=args.policy,
            seed=seed_index,
            config=args.config,
            updates=args.updates,
        )
        report = evaluate_saved(
            saved,
            args.env_id,
            args.env_kwargs,
            n_episodes=args.episodes,
            seed=args.seed,
            greedy=not args.sampled,
            max_steps=args.max_steps,
        )
        print(format_table(report), flush=True)
        if args.json:
            _write_json(Path(args.json), report)
        if args.video:
            n = write_video(saved, report, args.video)
            print(f"video: {args.video} ({n} frames)")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
