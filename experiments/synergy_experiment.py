"""The shared machinery of the paper's experiments (CliffCircular and River).

`run_experiment(spec, args)` trains every method x seeds as the lanes of one compiled program
(`synjax.runner.run_sweep`: one compile, the lanes sharded over the CPU cores), evaluates each
method's best weights on fresh episodes (sampled and greedy actions; also on a held-out env
where the spec names one; batched: one program per network kind and env), and writes
`curves.png`, `violins.png`, `results.md` and `results.json` beside the sweep's directory (one
subdirectory per method). `experiments/cliff_circular.py` and `experiments/river.py` are its
two specs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Importing the runner starts no JAX backend, so the CPU devices can still be chosen in
# run_experiment (jax itself, and synjax.envs through gymnax, are imported after that).
from synjax.run_lock import require_free
from synjax.runner import (
    METHOD_NAMES,
    balanced_order,
    configure_cpu_devices,
    default_compilation_cache,
    mean_se,
    run,
    run_sweep,
    use_compilation_cache,
)

LABELS = {
    **METHOD_NAMES,
    "dynamic_bc": "DynamicBC (evolving expert)",
    "ppo_static_bc_argmax": "PPO+StaticBC, argmax target",
    "ppo_dynamic_bc_argmax": "PPO+DynamicBC, argmax target",
    "dynamic_bc_argmax": "DynamicBC, argmax target",
}
N_FINAL_EVAL = 50


@dataclass(frozen=True)
class Spec:
    """One experiment: the env, the base configuration and the paper's figures to compare."""

    name: str  # results/<name>[_suffix]
    title: str
    env_id: str
    base: dict  # TrainConfig fields shared by every method
    paper: dict  # method -> {figure: value}
    env_kwargs: tuple[str, ...] = ()
    heldout_env_id: str | None = None  # evaluate best weights here too (generalisation)
    checkpoints: tuple[int, ...] = (85_000,)  # report the training return at these steps
    ylim: tuple[float, float] | None = None
    full_return: float | None = None  # a return that counts as a full episode / lap
    methods: tuple[str, ...] = ("ppo", "static_bc", "ppo_static_bc", "ppo_dynamic_bc")
    argmax_variants: bool = True
    trajectory_methods: tuple[str, ...] = ()  # river: the paper's trajectory figure


def parser(spec: Spec, default_steps: int) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=spec.title)
    p.add_argument(
        "--demos", default="scripted", metavar="{scripted,human,PATH}",
        help="the expert's demonstrations: the scripted demonstrator (default), 'human' (the "
        "paper's human demonstrations shipped with synjax, where there are some) or an .npz file",
    )  # fmt: skip
    p.add_argument("--out", default=None, help=f"results folder (default: results/{spec.name}[_human|_quick])")
    p.add_argument(
        "--expert-init", default=None, metavar="PATH",
        help="start every method's expert from these weights instead of training it (e.g. the "
        "paper's shared/data/paper_bc_expert_cliff.npz); results go to <out>_expert_init",
    )  # fmt: skip
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--steps", type=int, default=default_steps)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--seed-offset", type=int, default=None, metavar="K",
        help="run seeds K .. K + --seeds - 1 of the family (a piece of a larger sweep, e.g. one "
        "sitting's share; default out: results/<name>_seeds<K>-<last>); --merge joins the pieces",
    )  # fmt: skip
    p.add_argument("--quick", action="store_true", help="2 seeds, a fifth of the steps (labelled QUICK)")
    p.add_argument("--no-argmax", action="store_true", help="skip the argmax-target variants")
    p.add_argument(
        "--methods", nargs="+", choices=spec.methods, default=None,
        help="run only these methods (default: all)",
    )  # fmt: skip
    p.add_argument(
        "--train-only", action="store_true",
        help="train (or reload) the methods and stop: no best-weights evaluations, figures or "
        "results.md",
    )  # fmt: skip
    p.add_argument(
        "--resume", action="store_true",
        help="continue the sweep from its latest checkpoint in --out (a finished one is only "
        "reloaded); without it the sweep in --out is rewritten",
    )  # fmt: skip
    p.add_argument(
        "--one-program-per-method", action="store_true",
        help="train each method as its own program, one after the other (the way before the "
        "sweep; for benchmarks/experiment_time.py's comparison); implies --train-only",
    )  # fmt: skip
    p.add_argument(
        "--compile-cache", default=None, metavar="DIR",
        help="keep compiled programs in DIR, so a rerun with the same shapes loads them instead "
        "of compiling (default: ~/.cache/synjax/xla)",
    )  # fmt: skip
    p.add_argument("--no-compile-cache", action="store_true", help="compile everything afresh")
    p.add_argument(
        "--merge", nargs="+", default=None, metavar="PIECE",
        help="train nothing: join the results folders of pieces of this experiment (--seed-offset "
        "runs of one configuration whose seeds follow on from 0) into --out, as one run of all "
        "their seeds",
    )  # fmt: skip
    p.add_argument(
        "--chunk-updates", type=int, default=None, metavar="N",
        help="updates per chunk, i.e. between checkpoints (default: the experiment's; results do not depend on "
        "it); a resumed sweep keeps its own",
    )  # fmt: skip
    return p


def finish_args(spec: Spec, args):
    if args.quick:
        args.seeds, args.steps = 2, args.steps // 5
    if args.out is None:
        args.out = "results/" + spec.name + ("" if args.demos == "scripted" else "_human")
        args.out += ("_expert_init" if args.expert_init else "") + ("_quick" if args.quick else "")
        if args.seed_offset is not None:
            args.out += f"_seeds{args.seed_offset}-{args.seed_offset + args.seeds - 1}"
    return args


SWEEP_FILES = ("sweep.json", "summary.json", "timing.json", "checkpoints")


class NotOwnResults(ValueError):
    """An experiment's --out holds files that no run of an experiment wrote there."""


def clear_earlier_sweep(out: Path, names: list[str]) -> None:
    """Remove what an earlier fresh sweep of an experiment wrote in `out` (its `SWEEP_FILES`
    and configuration folders `names`), saying what; refuse a folder it cannot tell is one.

    Such a folder's `sweep.json` names each configuration's run directory `out/<name>` (as
    `run_experiment` writes it); anything else holding those names, a `synjax.train` run
    directory above all, is refused with nothing removed."""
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


def run_experiment(spec: Spec, args) -> int:
    """Run (or `--merge`) the experiment `spec` with the command line's `args`: 0, or 2 with
    one line on stderr for a mistake in them (a ValueError naming it)."""
    try:
        return _run_experiment(spec, args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def _run_experiment(spec: Spec, args) -> int:
    if args.merge:
        return merge_pieces(spec, [Path(d) for d in args.merge], Path(args.out))
    t_start = time.time()
    methods = [m for m in spec.methods if args.methods is None or m in args.methods]
    runs = [(m, m, {}) for m in methods]
    if spec.argmax_variants and not args.no_argmax:
        runs += [(f"{m}_argmax", m, {"action_target": "argmax"})
                 for m in ("ppo_static_bc", "ppo_dynamic_bc") if m in methods]  # fmt: skip
    configure_cpu_devices(args.seeds * len(runs))
    if not args.no_compile_cache:
        use_compilation_cache(args.compile_cache or default_compilation_cache())
    import jax

    from synjax.agents.config import TrainConfig
    from synjax.agents.networks import ActionSpec

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = TrainConfig(
        env_id=spec.env_id, env_kwargs=spec.env_kwargs, total_steps=args.steps,
        n_seeds=args.seeds, seed=args.seed, seed_offset=args.seed_offset or 0, demos=args.demos,
        expert_init=args.expert_init,
        checkpoint=True, progress=True,
        **spec.base,
    )  # fmt: skip
    resumable = args.resume and (out / "sweep.json").exists()
    saved = json.loads((out / "sweep.json").read_text())["configs"] if resumable else {}
    saved_chunk = next((c["chunk_updates"] for c in saved.values()), None)
    if saved_chunk and args.chunk_updates not in (None, saved_chunk):
        raise ValueError(f"--chunk-updates {args.chunk_updates}: the sweep in {out} runs in chunks "
                         f"of {saved_chunk} updates, which a resumed sweep keeps")  # fmt: skip
    chunk = saved_chunk if args.chunk_updates is None else args.chunk_updates
    base = base.replace(chunk_updates=chunk) if chunk is not None else base
    configs = {name: base.replace(method=method, run_dir=str(out / name), **extra)
               for name, method, extra in runs}  # fmt: skip
    env, env_params = base.make_env()
    action_spec = ActionSpec.of(env.action_space(env_params))
    eval_steps = base.eval_max_steps or int(env_params.max_steps_in_episode)
    eval_envs = {"": (env, env_params)}
    if spec.heldout_env_id:
        eval_envs["heldout_"] = base.make_env(spec.heldout_env_id)
    if args.one_program_per_method:
        return _train_one_program_per_method(configs, t_start)
    if resumable:
        expected = {n: c for n, c in configs.items() if n != "static_bc" or "ppo_static_bc" not in configs}
        if {n: TrainConfig.from_json(json.dumps(c)) for n, c in saved.items()} != expected:
            raise ValueError(f"{out} holds a sweep of other configurations; drop --resume")
    else:  # a fresh sweep: its files and directories in --out are rewritten
        require_free(out)  # not while another experiment is writing there
        clear_earlier_sweep(out, list(configs))
    # static_bc's expert is ppo_static_bc's (same seed keys, same demonstrations, never
    # retrained, evaluated with the same keys): read it off those lanes instead of training
    # five more lanes of PPO that static_bc would discard.
    derived = {n: "ppo_static_bc" for n in configs if n == "static_bc" and "ppo_static_bc" in configs}
    trained = {n: c for n, c in configs.items() if n not in derived}
    sweep = run_sweep(resume=out) if resumable else run_sweep(balanced_order(trained), run_dir=out)
    results = dict(sweep.runs)
    for name, source in derived.items():
        results[name] = static_expert_of(results[source], configs[name])
    results = {n: results[n] for n in configs}
    print(f"training: {time.time() - t_start:.1f} s{' (resumed)' if resumable else ''}, "
          f"compile {sweep.summary['compile_s'] or 0:.1f} s, "
          f"{sweep.summary['steps_per_s'] or 0:,.0f} env steps/s over {sweep.summary['lanes']} "
          f"lanes, 1 program")  # fmt: skip
    if args.train_only:
        return 0

    t_eval = time.time()
    final, policies = best_weights_evaluations(
        results, eval_envs, eval_steps, action_spec, jax.random.PRNGKey(args.seed + 12345)
    )
    switched = w3_switched(results)
    summary = summarise(spec, results, final, switched)
    summary["program"] = dict(sweep.summary, compile_cache=jax.config.jax_compilation_cache_dir or None)
    summary["config"] = json.loads(base.to_json())
    # What --merge needs of a piece beside its metrics.csv files: its seeds, w3 per seed, paths.
    summary["seeds"] = {"offset": base.seed_offset, "count": base.n_seeds}
    summary["quick"] = bool(args.quick)
    summary["w3_switched"] = switched
    (out / "results.json").write_text(json.dumps(summary, indent=2))
    figures(spec, results, final, out)
    if spec.trajectory_methods:
        paths = trajectory_paths(spec, policies, env, env_params, eval_steps, jax.random.PRNGKey(args.seed + 777))
        summary["trajectories"] = {n: [np.round(p, 4).tolist() for p in runs] for n, runs in paths.items()}
        trajectory_figure(spec, paths, env, out)
    # The whole experiment over all sittings: training (every sitting) and this sitting's rest.
    train_total = sweep.summary["wall_time_total_s"]
    summary["evaluation_s"] = time.time() - t_eval
    summary["total_wall_time_s"] = (
        None if train_total is None
        else train_total + (time.time() - t_start) - sweep.summary["wall_time_s"]
    )  # fmt: skip
    (out / "results.json").write_text(json.dumps(summary, indent=2))
    (out / "results.md").write_text(markdown(spec, summary, base, args))
    print((out / "results.md").read_text())
    return 0


def merge_pieces(spec: Spec, dirs: list[Path], out: Path) -> int:
    """Join pieces of one experiment into `out` as if all their seeds had trained together.

    A piece is the results folder of a run with `--seed-offset` (its results.json, sweep.json
    and one metrics.csv per trained method; the checkpoints are not needed). The pieces must
    hold one configuration apart from their seeds (and chunking, which results do not depend
    on), and their seeds must follow on from 0 without gaps or overlaps. Training metrics are
    the pieces' seeds side by side; the best weights of a method are the piece's whose
    evaluation during training peaked highest (the rule of one run over all seeds), with that
    piece's final evaluations and trajectories; the wall time is the pieces' sum.
    """
    from synjax.agents.config import TrainConfig
    from synjax.runner import RunResult, read_metrics_csv

    pieces = []
    for d in dirs:
        if not (d / "results.json").is_file() or not (d / "sweep.json").is_file():
            raise ValueError(f"--merge {d}: expected a piece's results folder (results.json and "
                             "sweep.json, from a finished run with --seed-offset)")  # fmt: skip
        pieces.append((d, json.loads((d / "results.json").read_text()),
                       json.loads((d / "sweep.json").read_text())["configs"]))  # fmt: skip
    pieces.sort(key=lambda p: p[1]["seeds"]["offset"])
    expected = 0
    for d, r, _ in pieces:
        first, count = r["seeds"]["offset"], r["seeds"]["count"]
        if first != expected:
            raise ValueError(f"--merge: {d} holds seeds {first}-{first + count - 1}; expected "
                             f"the next piece to start at seed {expected} (no gaps, no overlaps)")  # fmt: skip
        expected += count
    n_seeds = expected

    def family(c: dict) -> TrainConfig:  # what the pieces must share
        return TrainConfig.from_json(json.dumps(c)).replace(n_seeds=1, seed_offset=0, chunk_updates=1,
                                                            run_dir=None)  # fmt: skip

    d0, r0, c0 = pieces[0]
    for d, _, c in pieces[1:]:
        if c.keys() != c0.keys() or any(family(c[n]) != family(c0[n]) for n in c):
            raise ValueError(f"--merge: {d} trained other configurations than {d0}")
    base = TrainConfig.from_json(json.dumps(r0["config"])).replace(n_seeds=n_seeds, seed_offset=0)
    results = {}
    for name, c in c0.items():
        parts = [read_metrics_csv(d / name / "metrics.csv") for d, _, _ in pieces]
        metrics = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        config = TrainConfig.from_json(json.dumps(c)).replace(n_seeds=n_seeds, seed_offset=0, run_dir=None)
        results[name] = RunResult(run_dir=None, config=config, metrics=metrics, carry=None, summary={})
    if "static_bc" in r0["rows"] and "static_bc" not in results:  # read off ppo_static_bc, as in a run
        results["static_bc"] = static_expert_of(results["ppo_static_bc"], base.replace(method="static_bc"))
    results = {n: results[n] for n in r0["rows"] if n in results}
    final, paths = {}, {}
    for label in r0["final_eval"]:
        best = max(pieces, key=lambda p: np.nan_to_num(p[1]["final_eval"][label]["best_eval_during_training"],
                                                       nan=-np.inf))  # as nanargmax over seeds  # fmt: skip
        final[label] = dict(best[1]["final_eval"][label])
        final[label]["seed"] += best[1]["seeds"]["offset"]
        if label in best[1].get("trajectories", {}):
            paths[label] = [np.asarray(p) for p in best[1]["trajectories"][label]]
    switched = {n: [s for _, r, _ in pieces for s in r["w3_switched"][n]] for n in r0["w3_switched"]}
    summary = summarise(spec, results, final, switched)
    walls = [r.get("total_wall_time_s") for _, r, _ in pieces]
    summary.update(
        program=None, config=json.loads(base.to_json()), seeds={"offset": 0, "count": n_seeds},
        quick=r0.get("quick", False), w3_switched=switched,
        pieces=[{"folder": str(d), "seeds": r["seeds"], "total_wall_time_s": r.get("total_wall_time_s"),
                 "program": r.get("program")} for d, r, _ in pieces],
        total_wall_time_s=None if None in walls else float(sum(walls)),
    )  # fmt: skip
    if paths:
        summary["trajectories"] = {n: [p.tolist() for p in runs] for n, runs in paths.items()}
    out.mkdir(parents=True, exist_ok=True)
    figures(spec, results, final, out)
    if paths:
        trajectory_figure(spec, {n: paths[n] for n in spec.trajectory_methods if n in paths},
                          base.make_env()[0], out)  # fmt: skip
    (out / "results.json").write_text(json.dumps(summary, indent=2))
    args = argparse.Namespace(demos=base.demos, expert_init=base.expert_init, steps=base.total_steps,
                              quick=summary["quick"])  # fmt: skip
    (out / "results.md").write_text(markdown(spec, summary, base, args))
    print((out / "results.md").read_text())
    return 0


# What a static_bc run reports of its (untrained) agent: nothing.
AGENT_METRICS = ("policy_loss", "value_loss", "entropy", "action_loss", "approx_kl", "clip_frac",
                 "eval_return", "eval_length", "mean_return", "mean_length",
                 "action_share")  # fmt: skip


def static_expert_of(res, config):
    """The static_bc run that `res` (a ppo_static_bc run of the same seeds) contains: its
    expert's metrics and best weights as they are, its agent's metrics NaN, no episodes, w3 at
    `w3_init` (static_bc never switches). Equal to training static_bc itself (tested)."""
    m = dict(res.metrics)
    for k in AGENT_METRICS:
        if k in m:  # action_share only in programs with a filtered lane
            m[k] = np.full_like(m[k], np.nan)
    m["episodes"] = np.zeros_like(m["episodes"])
    m["w3"] = np.full_like(m["w3"], config.w3_init)
    return dataclasses.replace(res, run_dir=None, config=config, metrics=m)


def _train_one_program_per_method(configs, t_start: float) -> int:
    """Each configuration trained alone (`runner.run`), one after the other; prints the same
    training line as the sweep (compile summed over the programs)."""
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
    print(f"training: {time.time() - t_start:.1f} s, compile {compile_s:.1f} s, "
          f"{steps / train_s if train_s else 0:,.0f} env steps/s over {sum(c.n_seeds for c in configs.values())} "
          f"lanes, {len(configs)} programs")  # fmt: skip
    return 0


def best_weights_evaluations(results, eval_envs, eval_steps, action_spec, key):
    """Each method's best weights (the seed whose evaluation during training peaked, its
    parameters at that evaluation), `N_FINAL_EVAL` fresh episodes with sampled and with greedy
    actions on every env of `eval_envs`, every policy's episodes side by side in one program per
    env, in slots of the runs' `eval_episodes_per_slot` episodes. Returns `final` (label ->
    seed, best evaluation, returns per mode) and the greedy-able logits functions (label -> fn)
    for the trajectory figure. `action_spec`: the env's actions (`ActionSpec.of`)."""
    import jax
    import jax.numpy as jnp

    from synjax.agents.evaluation import evaluate_policies
    from synjax.agents.networks import ActorCritic, PolicyNet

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
        nets.setdefault("agent", ActorCritic(action_spec, cfg.hidden, cfg.torso))
        nets.setdefault("expert", PolicyNet(action_spec, cfg.bc_hidden, cfg.torso))
        for label, which in entries:
            ret = np.asarray(ev.best_agent_return if which == "agent" else syn.best_expert_return)
            s = int(np.nanargmax(ret))
            params = ev.best_agent_params if which == "agent" else syn.best_expert_params
            groups[which].append((label, s, float(ret[s]), jax.tree.map(lambda x, s=s: x[s], params)))
    apply = {"agent": lambda p, o: nets["agent"].apply(p, o)[0],
             "expert": lambda p, o: nets["expert"].apply(p, o)}  # fmt: skip
    per_slot = {res.config.eval_episodes_per_slot for res in results.values()}
    if len(per_slot) != 1:
        raise ValueError(f"eval_episodes_per_slot = {sorted(per_slot)}: expected one value for "
                         "all runs")  # fmt: skip
    (episodes_per_slot,) = per_slot
    final, policies = {}, {}
    kinds = [which for which, members in groups.items() if members]
    stacked = {which: jax.tree.map(lambda *x: jnp.stack(x), *[m[3] for m in groups[which]])
               for which in kinds}  # fmt: skip
    for which in kinds:
        for label, s, best_eval, params in groups[which]:
            final[label] = {"seed": s, "best_eval_during_training": best_eval}
            policies[label] = lambda o, p=params, a=apply[which]: a(p, o)
    for e, (prefix, (e_env, e_params)) in enumerate(eval_envs.items()):
        returns = evaluate_policies(
            jax.random.fold_in(key, e), [(apply[w], stacked[w]) for w in kinds], e_env, e_params,
            n_episodes=N_FINAL_EVAL, max_steps=eval_steps, action_spec=action_spec,
            episodes_per_slot=episodes_per_slot,
        )  # fmt: skip
        for which, r in zip(kinds, returns, strict=True):
            r = np.asarray(r)
            for i, (label, *_) in enumerate(groups[which]):
                final[label][prefix + "sampled"] = r[i, 0].tolist()
                final[label][prefix + "greedy"] = r[i, 1].tolist()
    return final, policies


def _at(metrics, name, steps):
    """Per-seed value of `name` at the last update at or before `steps` env steps."""
    x = metrics["env_steps"][0]
    i = int(np.searchsorted(x, steps, side="right")) - 1
    return metrics[name][:, max(i, 0)]


def w3_switched(results) -> dict[str, list[bool]]:
    """ppo_dynamic_bc run name -> per seed, whether its w3 switched (read off the final carry)."""
    return {n: np.asarray(r.carry.synergy.switched).tolist()
            for n, r in results.items() if r.config.grows_dataset}  # fmt: skip


def summarise(spec, results, final, switched):
    """The rows of results.md (method -> figure -> (mean, standard error) or count) and the
    final evaluations. `switched`: ppo_dynamic_bc run name -> per seed, whether w3 switched."""
    rows = {}
    for name, res in results.items():
        m = res.metrics
        row = {}
        if res.config.uses_ppo:
            for c in spec.checkpoints:
                row[f"return_{c // 1000}k"] = mean_se(_at(m, "mean_return", c))
            row["return_final"] = mean_se(m["mean_return"][:, -1])
            after = m["env_steps"][0] > 10_000
            row["length_after_10k"] = mean_se(np.nanmean(m["mean_length"][:, after], axis=1))
            ev = m["eval_return"]
            ev = ev[:, ~np.all(np.isnan(ev), 0)]
            row["eval_during_training_final"] = mean_se(ev[:, -1]) if ev.shape[1] else None
        if res.config.uses_expert:
            ee = m["expert_eval_return"]
            cols = ~np.all(np.isnan(ee), 0)
            if not cols.any():  # no evaluation fell inside the run
                rows[name] = row
                continue
            row["expert_eval_first"] = mean_se(ee[:, cols][:, 0])
            row["expert_eval_final"] = mean_se(ee[:, cols][:, -1])
            acc = m["expert_accuracy"][:, cols]
            row["expert_accuracy_first"] = mean_se(acc[:, 0])
            row["expert_accuracy_final"] = mean_se(acc[:, -1])
            if res.config.grows_dataset:
                row["dataset_final"] = mean_se(m["dataset_size"][:, cols][:, -1])
                row["w3_switched_seeds"] = int(np.sum(switched[name]))
        rows[name] = row
    for label, f in final.items():
        for mode in [k for k in f if k.endswith(("sampled", "greedy"))]:
            rows.setdefault(label, {})[f"best_weights_{mode}"] = mean_se(f[mode])
            if spec.full_return is not None:
                full = np.asarray(f[mode]) >= spec.full_return - 1e-4
                rows[label][f"best_weights_{mode}_full"] = int(np.sum(full))
    return {"rows": rows, "final_eval": final}


def _fmt(ms):
    if ms is None or ms[0] is None:
        return "-"
    m, se = ms
    return f"{m:.2f} ± {se:.2f}"


def _secs(v) -> str:
    return "not recorded" if v is None else f"{v:,.0f} s"


def _program_line(program: dict | None) -> str:
    """One sentence on the training program: lanes, devices, compile, throughput, wall."""
    if not program:
        return ""
    rate = program.get("steps_per_s")
    return (
        f"Training: every method as lanes of one program ({program['lanes']} lanes on "
        f"{len(program['devices'])} device(s)), {_secs(program.get('wall_time_total_s'))} over "
        f"all sittings; compile {_secs(program.get('compile_s'))}"
        f"{' (compilation cache: ' + program['compile_cache'] + ')' if program.get('compile_cache') else ''}; "
        f"{'-' if rate is None else f'{rate:,.0f}'} env steps/s over all lanes after compiling."
    )


def _pieces_line(summary: dict) -> str:
    """One sentence on the pieces a merged experiment was trained in ('' for one run)."""
    pieces = summary.get("pieces")
    if not pieces:
        return ""
    parts = [f"seeds {p['seeds']['offset']}-{p['seeds']['offset'] + p['seeds']['count'] - 1} "
             f"{_secs(p['total_wall_time_s'])}" for p in pieces]  # fmt: skip
    return (f"Trained in {len(pieces)} pieces (`--seed-offset`, each one program of every method, "
            f"joined with `--merge`): {', '.join(parts)}.")


def _seeds_text(config) -> str:
    """'5 seeds', or for a piece of a sweep 'seeds 2-3 (2 seeds)'."""
    n = f"{config.n_seeds} seed{'s' if config.n_seeds > 1 else ''}"
    if not config.seed_offset:
        return n
    return f"seeds {config.seed_offset}-{config.seed_offset + config.n_seeds - 1} ({n})"


def markdown(spec, summary, base, args):
    rows = summary["rows"]
    demos = {"scripted": "scripted demonstrator",
             "human": "the paper's human demonstrations (shipped with synjax)"}.get(args.demos, args.demos)  # fmt: skip
    expert = (f" The expert starts from the weights in {args.expert_init} (not trained on the "
              "demonstrations, which still fill its dataset)." if args.expert_init else "")  # fmt: skip
    ck = [f"return_{c // 1000}k" for c in spec.checkpoints]
    modes = ["sampled", "greedy"] + (["heldout_sampled", "heldout_greedy"] if spec.heldout_env_id else [])
    full = f"; full = return {spec.full_return:g}" if spec.full_return is not None else ""
    lines = [
        f"# {spec.title}: {_seeds_text(base)} x {args.steps:,} steps{' (QUICK)' if args.quick else ''}",
        "",
        f"total wall time: {_secs(summary.get('total_wall_time_s'))}",
        "",
        f"Demonstrations: {demos}.{expert} {_program_line(summary.get('program'))}{_pieces_line(summary)} "
        f"Returns: mean ± standard error over seeds of the "
        f"last-100-episode training return. Best weights: the single best (seed, evaluation) "
        f"weights by their evaluation during training ({'greedy' if base.eval_greedy else 'sampled'}"
        f" actions, {base.n_eval_episodes} episodes), then {N_FINAL_EVAL} fresh episodes with "
        f"sampled and with greedy actions (mean ± standard error over episodes{full})"
        + (f"; held-out: the same weights on {spec.heldout_env_id}." if spec.heldout_env_id else "."),
        "",
        "| method | " + " | ".join(f"return at {c // 1000}k" for c in spec.checkpoints)
        + " | final return | " + " | ".join(f"best weights, {m.replace('_', ' ')}" for m in modes)
        + " | mean length after 10k | paper |",
        "|" + "---|" * (len(ck) + len(modes) + 4),
    ]
    for name in LABELS:
        if name not in rows:
            continue
        r = rows[name]
        paper = spec.paper.get(name, {})
        ptxt = ", ".join(f"{k}: {v}" for k, v in paper.items()) or "-"
        ev = [
            f"{_fmt(r.get(f'best_weights_{m}'))}"
            + (f" ({r[f'best_weights_{m}_full']} full)" if f"best_weights_{m}_full" in r else "")
            for m in modes
        ]
        lines.append(
            f"| {LABELS[name]} | " + " | ".join(_fmt(r.get(k)) for k in ck)
            + f" | {_fmt(r.get('return_final'))} | " + " | ".join(ev)
            + f" | {_fmt(r.get('length_after_10k'))} | {ptxt} |"
        )
    lines += ["", "Expert (BC) figures:", "",
              "| run | expert eval, first | expert eval, final | accuracy first -> final | dataset rows (final) | seeds where w3 switched |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    for name in LABELS:
        r = rows.get(name, {})
        if "expert_eval_first" not in r:
            continue
        acc = f"{_fmt(r['expert_accuracy_first'])} -> {_fmt(r['expert_accuracy_final'])}"
        lines.append(
            f"| {LABELS[name]} | {_fmt(r['expert_eval_first'])} | {_fmt(r['expert_eval_final'])} | "
            f"{acc} | {_fmt(r.get('dataset_final'))} | {r.get('w3_switched_seeds', '-')} |"
        )
    lines += ["", "![curves](curves.png)", "", "![violins](violins.png)", ""]
    return "\n".join(lines)


def figures(spec, results, final, out):
    import matplotlib.pyplot as plt

    from synjax.plotting import plot_curves

    fig, axes = plt.subplots(1, 2 if "ppo_dynamic_bc_argmax" in results else 1, figsize=(13, 4.5), squeeze=False)
    for ax, suffix in zip(axes[0], ("", "_argmax"), strict=False):
        curves = {}
        for name in ("ppo", "ppo_static_bc" + suffix, "ppo_dynamic_bc" + suffix):
            if name in results:
                m = results[name].metrics
                curves[LABELS[name]] = (m["env_steps"][0], m["mean_return"])
        dyn = results.get("ppo_dynamic_bc" + suffix)
        if dyn is not None:
            m = dyn.metrics
            cols = ~np.all(np.isnan(m["expert_eval_return"]), 0)
            curves[LABELS["dynamic_bc" + suffix] + " (its evaluations)"] = (
                m["env_steps"][0][cols], m["expert_eval_return"][:, cols]
            )
        hl = {}
        if "static_bc" in results:
            e = results["static_bc"].metrics["expert_eval_return"]
            hl[f"BC expert ({np.nanmean(e):.2f})"] = float(np.nanmean(e))
        plot_curves(ax, curves, hl)
        ax.set_ylabel("mean episodic return (last 100 episodes)")
        if spec.ylim:
            ax.set_ylim(*spec.ylim)
        target = "full-distribution target (paper)" if suffix == "" else "argmax target (reference code)"
        ax.set_title(f"{spec.title}, {target}")
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=120)
    plt.close(fig)
    violin_figure(spec, final, out)


def violin_figure(spec, final, out):
    """violins.png: each method's final evaluation returns (`final[name][mode]`, a list of
    episode returns, as in results.json's "final_eval"), sampled above, greedy below."""
    import matplotlib.pyplot as plt

    labels = [n for n in LABELS if n in final]
    fig, axes = plt.subplots(2, 1, figsize=(max(6, 1.5 * len(labels)), 7.5), sharex=True)
    fig.suptitle(f"{spec.title}: the best weights of each method")
    for ax, mode in zip(axes, ("sampled", "greedy"), strict=True):
        ax.violinplot([final[n][mode] for n in labels], showmeans=True, showextrema=True)
        ax.set_ylabel("episodic return")
        ax.set_title(f"{len(final[labels[0]][mode])} evaluation episodes, {mode} actions", fontsize=10)
        ax.grid(alpha=0.3)
    axes[1].set_xticks(range(1, len(labels) + 1), [LABELS[n].replace(", ", ",\n") for n in labels], fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "violins.png", dpi=120)
    plt.close(fig)


def trajectory_paths(spec, policies, env, env_params, max_steps, key, n_runs=2):
    """The flights of the paper's trajectory figure: each of `spec.trajectory_methods`' best
    weights (`policies`: name -> logits function), greedy, from the same start poses (`n_runs`
    of them, from `key`) for up to `max_steps` steps or until the episode ends. Returns name ->
    one `(steps, 2)` array of positions per start pose."""
    import jax
    import jax.numpy as jnp

    from synjax.envs.state_obs import auto_reset_step

    step = auto_reset_step(env)

    names = [m for m in spec.trajectory_methods if m in policies]
    dims = env.action_space(env_params).nvec

    def flight(fn):
        """One jitted flight (reset, then `max_steps` greedy steps) of the policy `fn`."""

        def body(carry, k):
            obs, state, alive = carry
            logits = fn(obs[None])[0]
            parts = jnp.split(logits, np.cumsum(dims)[:-1])
            action = jnp.stack([jnp.argmax(p) for p in parts]).astype(jnp.int32)
            obs2, state2, _, term, trunc, _ = step(k, state, action, env_params)
            return (obs2, state2, alive & ~(term | trunc)), (state.pos, alive)

        def fly(k_reset):
            obs, state = env.reset(k_reset, env_params)  # the same start pose for every method
            init = (obs, state, jnp.bool_(True))
            return jax.lax.scan(body, init, jax.random.split(k_reset, max_steps))[1]

        return jax.jit(fly)

    flights = {name: flight(policies[name]) for name in names}
    paths = {name: [] for name in names}
    for i_run in range(n_runs):
        k_reset = jax.random.fold_in(key, i_run)
        for name in names:
            pos, alive = flights[name](k_reset)
            paths[name].append(np.asarray(pos)[np.asarray(alive)])
    return paths


def trajectory_figure(spec, paths, env, out, star_every=50):
    """The paper's trajectory figure: `paths` (`trajectory_paths`: name -> one path per start
    pose) on the top-down map, start poses side by side, a star every `star_every` steps, stars
    darker the farther along the path they are. Writes `trajectories.png`."""
    import matplotlib.colors as mcolors
    import matplotlib.pyplot as plt

    from synjax.data.river_demonstrator import river_of
    from synjax.envs.river import render_topdown

    names = list(paths)
    n_runs = len(next(iter(paths.values()))) if paths else 0
    fig, axes = plt.subplots(1, n_runs, figsize=(6.5 * n_runs, 6.5), squeeze=False)
    for i_run, ax in enumerate(axes[0]):
        trajs = [np.asarray(paths[name][i_run]).reshape(-1, 2) for name in names]
        render_topdown(river_of(env), trajectories=trajs, ax=ax, labels=[LABELS[n] for n in names])
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        for traj, name in zip(trajs, names, strict=True):
            along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(traj, axis=0), axis=1))])
            idx = np.arange(0, len(traj), star_every)
            frac = along[idx] / max(along[-1], 1e-6)
            base = np.array(mcolors.to_rgb(lines[LABELS[name]].get_color()))
            colours = base[None] * (1.0 - 0.7 * frac[:, None])  # darker the farther along
            ax.scatter(traj[idx, 0], traj[idx, 1], marker="*", s=160, c=colours,
                       edgecolors="k", linewidths=0.5, zorder=6)  # fmt: skip
        ax.set_title(f"run {i_run + 1}: the same start pose, greedy best weights")
    fig.suptitle(f"{spec.title}: trajectories (a star every {star_every} steps, darker = farther)")
    fig.tight_layout()
    fig.savefig(out / "trajectories.png", dpi=110)
    plt.close(fig)
