"""The experiment protocol: configurations trained as the lanes of one program, each method's
best weights evaluated on fresh episodes, pieces of a sweep merged (docs/configuration.md)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

# These start no JAX backend, so `start_backend` can still split the CPU (jax comes later).
from synjax.experiment.figures import figures, trajectory_figure, trajectory_paths
from synjax.experiment.report import markdown, summarise, w3_switched
from synjax.experiment.spec import N_FINAL_EVAL, Spec
from synjax.registry import evaluation_params
from synjax.run_lock import require_free
from synjax.runner import (
    RunInterrupted,
    balanced_order,
    configure_cpu_devices,
    default_compilation_cache,
    run,
    run_sweep,
    sigterm_as_interrupt,
    use_compilation_cache,
)


def start_backend(n_lanes: int, args: argparse.Namespace) -> None:
    """Before JAX starts: split the CPU over `n_lanes` lanes and keep compiled programs in
    `args.compile_cache` (default: synjax's cache; none with `args.no_compile_cache`)."""
    configure_cpu_devices(n_lanes)
    if not args.no_compile_cache:
        use_compilation_cache(args.compile_cache or default_compilation_cache())


def base_config(spec: Spec, args: argparse.Namespace, **fields):
    """The `TrainConfig` every run of `spec` shares: its env and base fields, the command
    line's steps, seeds and demonstrations, and `fields`."""
    from synjax.agents.config import TrainConfig

    return TrainConfig(
        env_id=spec.env_id,
        env_kwargs=spec.env_kwargs,
        total_steps=args.steps,
        n_seeds=args.seeds,
        seed=args.seed,
        demos=args.demos,
        expert_init=args.expert_init,
        progress=True,
        **fields,
        **spec.base,
    )


@dataclass(frozen=True)
class EvalEnvs:
    """Where best weights are evaluated: `envs` maps a results-key prefix ("" training,
    "heldout_") to `(env, env_params)`."""

    envs: dict[str, tuple[Any, Any]]
    max_steps: int
    action_spec: Any

    @classmethod
    def of(cls, spec: Spec, config) -> EvalEnvs:
        """The envs of `config` (its observation history included) and of `spec`."""
        from synjax.agents.networks import ActionSpec

        env, env_params = config.make_env()
        action_spec = ActionSpec.of(env.action_space(env_params))
        max_steps = config.eval_max_steps or int(env_params.max_steps_in_episode)
        envs = {"": (env, evaluation_params(env_params))}
        if spec.heldout_env_id:
            heldout, heldout_params = config.make_env(spec.heldout_env_id)
            envs["heldout_"] = (heldout, evaluation_params(heldout_params))
        return cls(envs=envs, max_steps=max_steps, action_spec=action_spec)


SWEEP_FILES = ("sweep.json", "summary.json", "timing.json", "checkpoints")


class NotOwnResults(ValueError):
    """An experiment's --out holds files that no run of an experiment wrote there."""


def clear_earlier_sweep(out: Path, names: list[str]) -> None:
    """Remove an earlier fresh sweep's `SWEEP_FILES` and folders `names` from `out`, saying
    what; `NotOwnResults` where its `sweep.json` does not name them (docs/configuration.md)."""
    present = [n for n in [*names, *SWEEP_FILES] if (out / n).exists()]
    if not present:
        return
    try:
        saved = json.loads((out / "sweep.json").read_text())["configs"]
        own = bool(saved) and all(
            Path(c["run_dir"]).name == name and Path(c["run_dir"]).parent.name == out.name
            for name, c in saved.items()
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        own = False
    if not own or (out / "config.json").exists():
        raise NotOwnResults(
            f"--out {out}: not a results folder of an experiment (it holds "
            f"{', '.join(present[:4])} but no sweep.json of one), and a fresh sweep would "
            "replace them; choose another --out, or --resume a sweep there"
        )
    print(f"clearing the earlier sweep in {out}: {', '.join(present)}", flush=True)
    for name in present:
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()


def prepare_sweep(out: Path, configs: dict, resume: bool) -> None:
    """Ready `out` for `train_program(configs, out, resume)`: a resumed sweep must have
    trained `configs` (ValueError otherwise); a fresh one needs `out` free of another
    experiment's writer, and clears an earlier sweep there (`clear_earlier_sweep`)."""
    from synjax.agents.config import TrainConfig

    if resume:
        saved = json.loads((out / "sweep.json").read_text())["configs"]
        expected = {
            n: c for n, c in configs.items() if n != "static_bc" or "ppo_static_bc" not in configs
        }
        if {n: TrainConfig.from_json(json.dumps(c)) for n, c in saved.items()} != expected:
            raise ValueError(f"{out} holds a sweep of other configurations; drop --resume")
    else:
        require_free(out)  # not while another experiment is writing there
        clear_earlier_sweep(out, list(configs))


def train_program(configs: dict, run_dir: Path, resume: bool = False, balance: bool = True):
    """Train `configs` (name -> `TrainConfig`) as the lanes of one program in `run_dir`;
    returns the sweep and its runs by name. static_bc is read off ppo_static_bc's lanes, whose
    expert it is (`static_expert_of`)."""
    derived = {
        n: "ppo_static_bc" for n in configs if n == "static_bc" and "ppo_static_bc" in configs
    }
    trained = {n: c for n, c in configs.items() if n not in derived}
    if resume:
        sweep = run_sweep(resume=run_dir)
    else:
        sweep = run_sweep(balanced_order(trained) if balance else trained, run_dir=run_dir)
    results = dict(sweep.runs)
    for name, source in derived.items():
        results[name] = static_expert_of(results[source], configs[name])
    return sweep, {n: results[n] for n in configs}


def interrupted_line(e: KeyboardInterrupt) -> str:
    """One line for an experiment stopped by Ctrl-C or SIGTERM: where its training stands and
    how to go on."""
    where = ""
    if isinstance(e, RunInterrupted) and e.run_dir is not None:
        where = (
            f"{e.run_dir} is as at its checkpoint after {e.kept} of {e.n_updates} updates; "
            if e.kept is not None
            else f"{e.run_dir} has no checkpoint yet; "
        )
    return f"interrupted: {where}the same command with --resume goes on from there"


def run_experiment(spec: Spec, args: argparse.Namespace) -> int:
    """Run (or `--merge`) the experiment `spec`: 0; 2 with one line on stderr for a mistake in
    `args`; 130 with one line when Ctrl-C or SIGTERM stops it (training stops as at a
    checkpoint)."""
    try:
        with sigterm_as_interrupt():
            return _run_experiment(spec, args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        print(interrupted_line(e), file=sys.stderr)
        return 130


def _run_experiment(spec: Spec, args: argparse.Namespace) -> int:
    if args.merge:
        return merge_pieces(spec, [Path(d) for d in args.merge], Path(args.out))
    t_start = time.time()
    methods = [m for m in spec.methods if args.methods is None or m in args.methods]
    runs = [(m, m, {}) for m in methods]
    if spec.argmax_variants and not args.no_argmax:
        runs += [
            (f"{m}_argmax", m, {"action_target": "argmax"})
            for m in ("ppo_static_bc", "ppo_dynamic_bc")
            if m in methods
        ]
    start_backend(args.seeds * len(runs), args)
    import jax

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = base_config(spec, args, seed_offset=args.seed_offset or 0, checkpoint=True)
    resumable = args.resume and (out / "sweep.json").exists()
    saved = json.loads((out / "sweep.json").read_text())["configs"] if resumable else {}
    saved_chunk = next((c["chunk_updates"] for c in saved.values()), None)
    if saved_chunk and args.chunk_updates not in (None, saved_chunk):
        raise ValueError(
            f"--chunk-updates {args.chunk_updates}: the sweep in {out} runs in chunks "
            f"of {saved_chunk} updates, which a resumed sweep keeps"
        )
    chunk = saved_chunk if args.chunk_updates is None else args.chunk_updates
    base = base.replace(chunk_updates=chunk) if chunk is not None else base
    configs = {
        name: base.replace(method=method, run_dir=str(out / name), **extra)
        for name, method, extra in runs
    }
    where = EvalEnvs.of(spec, base)
    if args.one_program_per_method:
        return _train_one_program_per_method(configs, t_start)
    prepare_sweep(out, configs, resumable)
    sweep, results = train_program(configs, out, resume=resumable)
    print(
        f"training: {time.time() - t_start:.1f} s{' (resumed)' if resumable else ''}, "
        f"compile {sweep.summary['compile_s'] or 0:.1f} s, "
        f"{sweep.summary['steps_per_s'] or 0:,.0f} env steps/s over {sweep.summary['lanes']} "
        f"lanes, 1 program"
    )
    if args.train_only:
        return 0

    t_eval = time.time()
    final, policies = best_weights_evaluations(results, where, args.seed)
    switched = w3_switched(results)
    summary = summarise(spec, results, final, switched)
    cache = jax.config.jax_compilation_cache_dir or None
    summary["program"] = dict(sweep.summary, compile_cache=cache)
    summary["config"] = json.loads(base.to_json())
    # what --merge needs of a piece beside its metrics.csv files
    summary["seeds"] = {"offset": base.seed_offset, "count": base.n_seeds}
    summary["quick"] = bool(args.quick)
    summary["w3_switched"] = switched
    (out / "results.json").write_text(json.dumps(summary, indent=2))
    figures(spec, results, final, out)
    if spec.trajectory_methods:
        env, env_params = where.envs[""]
        key = jax.random.PRNGKey(args.seed + 777)
        paths = trajectory_paths(spec, policies, env, env_params, where.max_steps, key)
        summary["trajectories"] = {
            n: [np.round(p, 4).tolist() for p in runs] for n, runs in paths.items()
        }
        trajectory_figure(spec, paths, env, out)
    # over all sittings: training (every sitting) and this sitting's rest
    train_total = sweep.summary["wall_time_total_s"]
    summary["evaluation_s"] = time.time() - t_eval
    summary["total_wall_time_s"] = (
        None
        if train_total is None
        else train_total + (time.time() - t_start) - sweep.summary["wall_time_s"]
    )
    (out / "results.json").write_text(json.dumps(summary, indent=2))
    (out / "results.md").write_text(markdown(spec, summary, base, args))
    print((out / "results.md").read_text())
    return 0


def merge_pieces(spec: Spec, dirs: list[Path], out: Path) -> int:
    """Join `--seed-offset` pieces of one experiment into `out` as if all their seeds had
    trained together (the rules: docs/configuration.md, "A sweep in pieces")."""
    from synjax.agents.config import TrainConfig
    from synjax.runner import RunResult, read_metrics_csv

    pieces = []
    for d in dirs:
        if not (d / "results.json").is_file() or not (d / "sweep.json").is_file():
            raise ValueError(
                f"--merge {d}: expected a piece's results folder (results.json and "
                "sweep.json, from a finished run with --seed-offset)"
            )
        results_json = json.loads((d / "results.json").read_text())
        pieces.append((d, results_json, json.loads((d / "sweep.json").read_text())["configs"]))
    pieces.sort(key=lambda p: p[1]["seeds"]["offset"])
    expected = 0
    for d, r, _ in pieces:
        first, count = r["seeds"]["offset"], r["seeds"]["count"]
        if first != expected:
            raise ValueError(
                f"--merge: {d} holds seeds {first}-{first + count - 1}; expected "
                f"the next piece to start at seed {expected} (no gaps, no overlaps)"
            )
        expected += count
    n_seeds = expected

    def family(c: dict) -> TrainConfig:  # what the pieces must share
        config = TrainConfig.from_json(json.dumps(c))
        return config.replace(n_seeds=1, seed_offset=0, chunk_updates=1, run_dir=None)

    d0, r0, c0 = pieces[0]
    for d, _, c in pieces[1:]:
        if c.keys() != c0.keys() or any(family(c[n]) != family(c0[n]) for n in c):
            raise ValueError(f"--merge: {d} trained other configurations than {d0}")
    base = TrainConfig.from_json(json.dumps(r0["config"])).replace(n_seeds=n_seeds, seed_offset=0)
    results = {}
    for name, c in c0.items():
        parts = [read_metrics_csv(d / name / "metrics.csv") for d, _, _ in pieces]
        metrics = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        config = TrainConfig.from_json(json.dumps(c))
        config = config.replace(n_seeds=n_seeds, seed_offset=0, run_dir=None)
        results[name] = RunResult(
            run_dir=None, config=config, metrics=metrics, carry=None, summary={}
        )
    if (
        "static_bc" in r0["rows"] and "static_bc" not in results
    ):  # read off ppo_static_bc, as in a run
        static = base.replace(method="static_bc")
        results["static_bc"] = static_expert_of(results["ppo_static_bc"], static)
    results = {n: results[n] for n in r0["rows"] if n in results}
    final, paths = {}, {}
    for label in r0["final_eval"]:
        best = max(pieces, key=lambda p, label=label: _peak(p[1], label))
        final[label] = dict(best[1]["final_eval"][label])
        final[label]["seed"] += best[1]["seeds"]["offset"]
        if label in best[1].get("trajectories", {}):
            paths[label] = [np.asarray(p) for p in best[1]["trajectories"][label]]
    switched = {
        n: [s for _, r, _ in pieces for s in r["w3_switched"][n]] for n in r0["w3_switched"]
    }
    summary = summarise(spec, results, final, switched)
    walls = [r.get("total_wall_time_s") for _, r, _ in pieces]
    summary.update(
        program=None,
        config=json.loads(base.to_json()),
        seeds={"offset": 0, "count": n_seeds},
        quick=r0.get("quick", False),
        w3_switched=switched,
        pieces=[
            {
                "folder": str(d),
                "seeds": r["seeds"],
                "total_wall_time_s": r.get("total_wall_time_s"),
                "program": r.get("program"),
            }
            for d, r, _ in pieces
        ],
        total_wall_time_s=None if None in walls else float(sum(walls)),
    )
    if paths:
        summary["trajectories"] = {n: [p.tolist() for p in runs] for n, runs in paths.items()}
    out.mkdir(parents=True, exist_ok=True)
    figures(spec, results, final, out)
    if paths:
        drawn = {n: paths[n] for n in spec.trajectory_methods if n in paths}
        trajectory_figure(spec, drawn, base.make_env()[0], out)
    (out / "results.json").write_text(json.dumps(summary, indent=2))
    args = argparse.Namespace(
        demos=base.demos,
        expert_init=base.expert_init,
        steps=base.total_steps,
        quick=summary["quick"],
    )
    (out / "results.md").write_text(markdown(spec, summary, base, args))
    print((out / "results.md").read_text())
    return 0


def _peak(piece_results: dict, label: str) -> float:
    """A piece's best evaluation during training of `label` (NaN lowest, as nanargmax)."""
    return np.nan_to_num(
        piece_results["final_eval"][label]["best_eval_during_training"], nan=-np.inf
    )


# What a static_bc run reports of its (untrained) agent: nothing.
AGENT_METRICS = (
    "policy_loss",
    "value_loss",
    "entropy",
    "action_loss",
    "approx_kl",
    "clip_frac",
    "eval_return",
    "eval_length",
    "mean_return",
    "mean_length",
    "action_share",
)


def static_expert_of(res, config):
    """The static_bc run inside the ppo_static_bc run `res`: its expert as is, agent metrics
    NaN, w3 at `w3_init`. Equal to training static_bc itself (tested)."""
    m = dict(res.metrics)
    for k in AGENT_METRICS:
        if k in m:  # action_share only in programs with a filtered lane
            m[k] = np.full_like(m[k], np.nan)
    m["episodes"] = np.zeros_like(m["episodes"])
    m["w3"] = np.full_like(m["w3"], config.w3_init)
    return dataclasses.replace(res, run_dir=None, config=config, metrics=m)


def _train_one_program_per_method(configs, t_start: float) -> int:
    """Each configuration trained alone, one after the other; prints the sweep's line."""
    compile_s, steps, train_s = 0.0, 0, 0.0
    for name, cfg in configs.items():
        t = time.time()
        res = run(cfg.replace(run_dir=None, checkpoint=False), write=False)
        print(f"{name}: {time.time() - t:.1f} s", flush=True)
        compile_s += res.summary["compile_s"] or 0.0
        if res.summary["steps_per_s"]:
            lane_steps = cfg.n_updates * cfg.rollout_steps * cfg.n_seeds
            steps += lane_steps
            train_s += lane_steps / res.summary["steps_per_s"]
    lanes = sum(c.n_seeds for c in configs.values())
    print(
        f"training: {time.time() - t_start:.1f} s, compile {compile_s:.1f} s, "
        f"{steps / train_s if train_s else 0:,.0f} env steps/s over {lanes} "
        f"lanes, {len(configs)} programs"
    )
    return 0


def best_weights_evaluations(results, where: EvalEnvs, seed: int):
    """Each method's best weights (of the seed whose evaluation peaked) on `N_FINAL_EVAL`
    sampled and greedy episodes per env of `where`, one program per env.

    Returns `final` (label -> seed, best evaluation, returns per mode) and the logits
    functions (label -> fn) for the trajectory figure."""
    import jax
    import jax.numpy as jnp

    from synjax.agents.evaluation import evaluate_policies
    from synjax.agents.networks import ActorCritic, PolicyNet

    key = jax.random.PRNGKey(seed + 12345)
    groups = {"agent": [], "expert": []}  # (label, seed, best eval, params)
    nets = {}
    for name, res in results.items():
        cfg, syn, ev = res.config, res.carry.synergy, res.carry.evaluation
        entries = []
        if cfg.uses_ppo:
            entries.append((name, "agent"))
        if cfg.method == "static_bc":
            entries.append((name, "expert"))
        if cfg.method == "ppo_dynamic_bc":
            entries.append((name.replace("ppo_", "", 1), "expert"))
        nets.setdefault("agent", ActorCritic(where.action_spec, cfg.hidden, cfg.torso))
        nets.setdefault("expert", PolicyNet(where.action_spec, cfg.bc_hidden, cfg.torso))
        for label, which in entries:
            ret = np.asarray(ev.best_agent_return if which == "agent" else syn.best_expert_return)
            s = int(np.nanargmax(ret))
            params = ev.best_agent_params if which == "agent" else syn.best_expert_params
            best = jax.tree.map(lambda x, s=s: x[s], params)
            groups[which].append((label, s, float(ret[s]), best))
    apply = {
        "agent": lambda p, o: nets["agent"].apply(p, o)[0],
        "expert": lambda p, o: nets["expert"].apply(p, o),
    }
    per_slot = {res.config.eval_episodes_per_slot for res in results.values()}
    if len(per_slot) != 1:
        raise ValueError(
            f"eval_episodes_per_slot = {sorted(per_slot)}: expected one value for all runs"
        )
    (episodes_per_slot,) = per_slot
    final, policies = {}, {}
    kinds = [which for which, members in groups.items() if members]
    stacked = {
        which: jax.tree.map(lambda *x: jnp.stack(x), *[m[3] for m in groups[which]])
        for which in kinds
    }
    for which in kinds:
        for label, s, best_eval, params in groups[which]:
            final[label] = {"seed": s, "best_eval_during_training": best_eval}
            policies[label] = lambda o, p=params, a=apply[which]: a(p, o)
    for e, (prefix, (e_env, e_params)) in enumerate(where.envs.items()):
        returns = evaluate_policies(
            jax.random.fold_in(key, e),
            [(apply[w], stacked[w]) for w in kinds],
            e_env,
            e_params,
            n_episodes=N_FINAL_EVAL,
            max_steps=where.max_steps,
            action_spec=where.action_spec,
            episodes_per_slot=episodes_per_slot,
        )
        for which, r in zip(kinds, returns, strict=True):
            r = np.asarray(r)
            for i, (label, *_) in enumerate(groups[which]):
                final[label][prefix + "sampled"] = r[i, 0].tolist()
                final[label][prefix + "greedy"] = r[i, 1].tolist()
    return final, policies
