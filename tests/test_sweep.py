"""Several methods as the lanes of one program: each lane equals its method alone; the sweep's
run directory, resume and errors."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from synjax.agents.config import TrainConfig
from synjax.agents.lanes import LaneValues
from synjax.runner import (
    balanced_order,
    expert_sources,
    init_lanes,
    program_inputs,
    read_metrics_csv,
    run,
    run_sweep,
)

BASE = TrainConfig(
    env_id="CliffCircular-v0",
    total_steps=6 * 512,
    n_envs=8,
    rollout_steps=512,
    minibatch_size=128,
    update_epochs=2,
    n_seeds=2,
    eval_interval=1024,
    n_eval_episodes=4,
    n_demo_episodes=10,
    bc_init_epochs=2,
    bc_retrain_epochs=2,
    bc_retrain_latest=500,
    dataset_capacity=4000,
    t_reward=-200.0,
    progress=False,
    chunk_updates=3,
)
# Every switch mixed: PPO on/off, expert on/off, growth on/off, soft (the static expert's) and
# argmax targets, two w3 rules, and a traced hyperparameter that differs.
CONFIGS = {
    "ppo": BASE.replace(method="ppo", lr=1e-3),
    "static_bc": BASE.replace(method="static_bc", n_seeds=1),
    "ppo_dynamic_bc_argmax": BASE.replace(
        action_target="argmax", w3_switch="threshold", w3_switch_return=-50.0
    ),
    # the static expert again, inside PPO (experiments read static_bc off it)
    "ppo_static_bc": BASE.replace(method="ppo_static_bc", n_seeds=1),
    # the next steps' switches (issue 16): rollout transitions by advantage and evaluation
    # trajectories by return, w3 both ways, the per-state action-loss filter
    "ppo_dynamic_bc_next": BASE.replace(
        n_seeds=1,
        dataset_selection="both",
        w3_switch="follow",
        action_filter="advantage",
        adv_top_fraction=0.02,
    ),
}
# Each compared with its run alone (the next steps' lane costs one more compile: slow).
ALONE = (
    "ppo",
    "static_bc",
    # the dynamic lanes' sweep-vs-alone twins: the dataset test below checks them in a sweep
    pytest.param("ppo_dynamic_bc_argmax", marks=pytest.mark.slow),
    pytest.param("ppo_dynamic_bc_next", marks=pytest.mark.slow),
)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    return run_sweep(CONFIGS, run_dir=tmp_path_factory.mktemp("sweep") / "s")


@pytest.fixture(scope="module")
def alone():
    cache: dict = {}

    def get(name):
        if name not in cache:
            cache[name] = run(CONFIGS[name], write=False)
        return cache[name]

    return get


@pytest.mark.parametrize("name", ALONE)
def test_each_lane_equals_its_method_alone(sweep, alone, name):
    lane, single = sweep.runs[name], alone(name)
    # A program with a filtered lane reports the filter's share for every lane.
    assert set(lane.metrics) == set(single.metrics) | {"action_share"}
    for k, v in single.metrics.items():
        assert lane.metrics[k].shape == v.shape, k
        np.testing.assert_array_equal(np.isnan(lane.metrics[k]), np.isnan(v), err_msg=k)
        np.testing.assert_allclose(lane.metrics[k], v, rtol=1e-5, atol=1e-6, err_msg=k)
    for a, b in zip(lane.summary["seeds"], single.summary["seeds"], strict=True):
        assert a.keys() == b.keys()
        for k in a:
            assert (a[k] is None) == (b[k] is None), k
            assert a[k] is None or a[k] == pytest.approx(b[k], rel=1e-5, abs=1e-6), k


def test_seed_offset_runs_the_later_seeds_of_a_family(alone):
    """A sweep in pieces: seeds 1 and 2 (n_seeds 2 at seed_offset 1) begin with seed 1 of the
    run of seeds 0 and 1 (to float rounding), and seed 0 they do not. The same lane count as
    that run, so the same compiled program."""
    whole = alone("ppo").metrics
    piece = run(CONFIGS["ppo"].replace(seed_offset=1), write=False).metrics
    for k, v in piece.items():
        np.testing.assert_allclose(v[0], whole[k][1], rtol=1e-5, atol=1e-6, err_msg=k)
    assert not np.allclose(piece["mean_return"][0], whole["mean_return"][0], equal_nan=True)


def test_switches_do_what_the_methods_say(sweep):
    m = {n: r.metrics for n, r in sweep.runs.items()}
    assert (
        np.isnan(m["static_bc"]["policy_loss"]).all()
        and np.isnan(m["static_bc"]["eval_return"]).all()
    )
    assert np.isnan(m["ppo"]["expert_eval_return"]).all() and (m["ppo"]["w3"] == 0).all()
    dyn = m["ppo_dynamic_bc_argmax"]
    assert (m["ppo"]["action_loss"] == 0).all() and (dyn["action_loss"] > 0).all()
    evals = ~np.isnan(dyn["eval_return"][0])
    assert evals.sum() == 3 and (dyn["rows_added"][:, evals] > 0).all()
    assert (np.nan_to_num(m["static_bc"]["rows_added"]) == 0).all()
    assert (m["static_bc"]["dataset_size"][:, evals] == m["static_bc"]["dataset_size"][0, 1]).all()
    # threshold -50: the first evaluation switches w3 from 1.0 to 0.2
    assert dyn["w3"][0, 0] == 1.0 and dyn["w3"][0, -1] == pytest.approx(0.2)
    # The next steps' lane: its filter weighs some states 0 (the others' weigh all 1, PPO's
    # none); its rollouts add rows between evaluations, so every evaluation retrains.
    nxt = m["ppo_dynamic_bc_next"]
    assert (0 < nxt["action_share"]).all() and (nxt["action_share"] < 1).all()
    assert (dyn["action_share"] == 1).all() and np.isnan(m["ppo"]["action_share"]).all()
    assert (nxt["expert_retrained"][:, evals] == 1).all()
    assert set(np.unique(nxt["w3"])) <= {1.0, np.float32(0.2)}


def test_static_bc_is_read_off_ppo_static_bc(sweep):
    """The experiments' shortcut: static_bc's run equals the static expert inside
    ppo_static_bc's run of the same seed (same keys, demonstrations, evaluations)."""
    from synjax.experiment import static_expert_of

    derived = static_expert_of(sweep.runs["ppo_static_bc"], CONFIGS["static_bc"])
    trained = sweep.runs["static_bc"]
    assert set(derived.metrics) == set(trained.metrics)
    for k, v in trained.metrics.items():
        np.testing.assert_array_equal(derived.metrics[k], v, err_msg=k)
    for which in ("best_expert_params", "best_expert_return", "expert_params"):
        a, b = getattr(derived.carry.synergy, which), getattr(trained.carry.synergy, which)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_array_equal(x, y, err_msg=which)


def test_sweep_directory(sweep):
    d = sweep.run_dir
    saved = json.loads((d / "sweep.json").read_text())["configs"]
    assert {n: TrainConfig.from_json(json.dumps(c)) for n, c in saved.items()} == CONFIGS
    for name, c in CONFIGS.items():
        assert TrainConfig.from_json((d / name / "config.json").read_text()) == c
        csv = read_metrics_csv(d / name / "metrics.csv")
        np.testing.assert_array_equal(csv["mean_return"], sweep.runs[name].metrics["mean_return"])
        assert (d / name / "curves.png").exists()
        assert json.loads((d / name / "summary.json").read_text())["n_seeds"] == c.n_seeds
    s = json.loads((d / "summary.json").read_text())
    assert s["lanes"] == 7 and s["configs"]["static_bc"] == 1 and s["compile_s"] > 0
    assert (d / "checkpoints").is_dir()


def test_load_sweep_checkpoint_is_every_lane_in_order(sweep):
    from synjax.runner import load_sweep_checkpoint

    configs, carry, updates = load_sweep_checkpoint(sweep.run_dir)
    assert configs == CONFIGS and updates == 6
    start = 0
    for name, c in CONFIGS.items():  # each configuration's seeds in a row, as the sweep ran them
        mine = jax.tree.map(lambda x, s=start, c=c: x[s : s + c.n_seeds], carry)
        for a, b in zip(
            jax.tree.leaves(mine.ppo.params),
            jax.tree.leaves(sweep.runs[name].carry.ppo.params),
            strict=True,
        ):
            np.testing.assert_array_equal(a, b, err_msg=name)
        start += c.n_seeds
    assert start == jax.tree.leaves(carry)[0].shape[0]
    with pytest.raises(ValueError, match="not a sweep directory"):
        load_sweep_checkpoint(sweep.run_dir / "ppo")


def test_the_static_lanes_keep_their_expert_and_dataset(sweep):
    """test_synergy.py's checks of the static methods (its slow set), on the sweep's lanes:
    from the checkpoint after 3 updates to the one after 6, static_bc and ppo_static_bc keep
    their expert, its optimiser state and their dataset, and static_bc its policy (it never
    steps the training envs), while the growing lane's expert changes; static_bc's w3 stays at
    w3_init, and ppo_static_bc's expert gives PPO an action loss."""
    from synjax.runner import load_sweep_checkpoint

    carries = {u: load_sweep_checkpoint(sweep.run_dir, u)[1] for u in (3, 6)}

    def lanes(name: str, updates: int):
        start = 0
        for n, c in CONFIGS.items():
            if n == name:
                return jax.tree.map(lambda x, s=start, c=c: x[s : s + c.n_seeds], carries[updates])
            start += c.n_seeds

    def same(a, b) -> bool:
        la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
        return len(la) == len(lb) and all(
            np.array_equal(x, y, equal_nan=np.issubdtype(x.dtype, np.floating))
            for x, y in zip(la, lb, strict=True)
        )

    for name in ("static_bc", "ppo_static_bc"):
        before, after = lanes(name, 3).synergy, lanes(name, 6).synergy
        for which in ("expert_params", "expert_opt_state", "dataset"):
            assert same(getattr(before, which), getattr(after, which)), (name, which)
        m = sweep.runs[name].metrics
        assert (np.nan_to_num(m["expert_retrained"]) == 0).all(), name
    grows = "ppo_dynamic_bc_argmax"
    assert not same(lanes(grows, 3).synergy.expert_params, lanes(grows, 6).synergy.expert_params)
    assert same(lanes("static_bc", 3).ppo.params, lanes("static_bc", 6).ppo.params)
    static = sweep.runs["static_bc"].metrics
    assert np.isnan(static["mean_return"]).all() and (static["episodes"] == 0).all()
    assert (static["w3"] == CONFIGS["static_bc"].w3_init).all()
    assert (sweep.runs["ppo_static_bc"].metrics["action_loss"] > 0).all()


def test_sweep_resume_is_exact(sweep, tmp_path):
    import shutil

    d = tmp_path / "s"
    shutil.copytree(sweep.run_dir, d)
    # Roll back to the checkpoint after 3 updates, as if killed in the second chunk.
    for p in (d / "checkpoints").iterdir():
        if p.name == "6":
            shutil.rmtree(p)
    again = run_sweep(resume=d)
    for name in CONFIGS:
        first = read_metrics_csv(sweep.run_dir / name / "metrics.csv")
        second = read_metrics_csv(d / name / "metrics.csv")
        for k, v in first.items():
            np.testing.assert_array_equal(second[k], v, err_msg=f"{name} {k}")
        assert (d / name / "metrics.csv").read_bytes() == (
            sweep.run_dir / name / "metrics.csv"
        ).read_bytes()
    assert again.summary["lanes"] == 7


def test_the_dataset_grows_in_place_in_a_program_of_several_methods():
    """Lanes that grow their dataset beside lanes that do not: the chunk program writes the
    new rows in place, so its temporary buffers stay well under one dataset (selecting between
    a grown and an old dataset per lane would need another whole one: gigabytes of camera
    frames). Without dedup, as the river experiments run (dedup's sort of the rows needs
    copies of its own). Compiled only, not run."""
    import jax.numpy as jnp

    from synjax.runner.checkpoints import _abstract
    from synjax.runner.loop import _program

    big = {
        "ppo": BASE.replace(method="ppo", n_seeds=1, dataset_capacity=100_000, dedup=False),
        "grows": BASE.replace(n_seeds=1, dataset_capacity=100_000, dedup=False),
    }
    prog = _program(big, None)
    like = _abstract(prog.init_fn, prog.keys, prog.hp, prog.sharding)
    compiled = prog.chunk_fn.lower(like, prog.hp, jnp.int32(0)).compile()
    per_device = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(like.synergy.dataset))
    per_device /= 1 if prog.sharding is None else len(prog.sharding.mesh.devices)
    assert compiled.memory_analysis().temp_size_in_bytes < 0.5 * per_device


def test_lane_layout_bounds_the_expert_retraining_per_block():
    """The lanes that grow their dataset, in order (padding lanes copy lane 0), and the most
    of them in any block of lanes a device evaluates: the lanes its retraining computes."""
    cfgs = [
        BASE.replace(method=m, n_seeds=n)
        for m, n in (("ppo", 1), ("ppo_dynamic_bc", 2), ("ppo_static_bc", 1))
    ]
    lanes = LaneValues.of(cfgs, 6)
    assert lanes.grows_by_lane == (False, True, True, False, False, False)
    assert lanes.retrains_some_lanes()
    assert [lanes.retrain_bound(6, b) for b in (1, 2, 3, 6)] == [1, 1, 2, 2]
    with pytest.raises(ValueError, match="6 lanes in blocks of 4"):
        lanes.retrain_bound(6, 4)
    with pytest.raises(ValueError, match="at least the 4 lanes"):
        LaneValues.of(cfgs, 3)
    assert not LaneValues.of(cfgs[1:2], 2).retrains_some_lanes()  # every lane grows
    assert LaneValues.of(cfgs).grows_by_lane == ()  # layout unknown: retrain in every lane


def test_balanced_order_spreads_the_growing_lanes_over_the_devices():
    configs = {
        m: BASE.replace(method=m, n_seeds=5) for m in ("ppo", "ppo_static_bc", "ppo_dynamic_bc")
    }
    # 16 lanes on 2 devices: the 5 growing lanes 3 + 2 instead of 0 + 5
    assert list(balanced_order(configs, devices=2)) == ["ppo", "ppo_dynamic_bc", "ppo_static_bc"]
    assert list(balanced_order(configs, devices=1)) == list(configs)
    given = {n: configs[n] for n in ("ppo_static_bc", "ppo_dynamic_bc", "ppo")}  # 3 + 2 already
    assert list(balanced_order(given, devices=2)) == list(given)


def test_lanes_with_one_initial_expert_train_it_once():
    """The methods' seed i share a key, so their initial experts are one (a PPO lane carries
    it unused); a lane with other BC hyperparameters trains its own. The carry of every lane
    equals `vmap(init)`'s (to float rounding: the BC training's dots see another lane count)."""
    configs = {
        "ppo": BASE.replace(method="ppo"),
        "dyn": BASE,
        "static": BASE.replace(method="ppo_static_bc", n_seeds=1),
        "other_lr": BASE.replace(method="ppo_static_bc", n_seeds=1, bc_lr=3e-4),
    }
    trainer, keys, hp, _ = program_inputs(configs, n_padded=6)
    sources = expert_sources(keys, hp)
    assert sources == (0, 1, 0, 1, 0, 5)
    shared = jax.jit(lambda k, h: init_lanes(trainer, k, h, sources))(keys, hp)
    every = jax.jit(jax.vmap(trainer.init))(keys, hp)
    for a, b in zip(jax.tree.leaves(shared), jax.tree.leaves(every), strict=True):
        if np.issubdtype(a.dtype, np.floating):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
        else:
            np.testing.assert_array_equal(a, b)
    lr_params = jax.tree.leaves(shared.synergy.expert_params)[0]
    assert not np.allclose(lr_params[5], lr_params[0])  # its own expert


RETRAIN_ON_TWO_DEVICES = """
import copy, dataclasses, os
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
import jax, numpy as np
from synjax.agents.config import TrainConfig
from synjax.runner.lanes import lane_block_map, lane_sharding, program_inputs
base = TrainConfig(env_id="CliffCircular-v0", total_steps=1024, n_envs=8, rollout_steps=512,
    minibatch_size=128, update_epochs=1, n_seeds=1, n_eval_episodes=4, n_demo_episodes=10,
    bc_init_epochs=1, bc_retrain_epochs=2, bc_retrain_latest=300, dataset_capacity=4000,
    t_reward=-1e9, progress=False)
configs = {"ppo": base.replace(method="ppo"), "dyn": base.replace(n_seeds=2),
           "static": base.replace(method="ppo_static_bc")}
trainer, keys, hp, lanes = program_inputs(configs)
sharding = lane_sharding(4)
carry = jax.jit(jax.vmap(trainer.init), out_shardings=sharding)(keys, hp)
assert trainer.lanes.retrain_bound(4, 2) == 1  # blocks (ppo, dyn) and (dyn, static)
every_lane = copy.copy(trainer)
every_lane.lanes = dataclasses.replace(trainer.lanes, grows_by_lane=())
ks = jax.random.split(jax.random.PRNGKey(3), 4)
out = {}
for name, t in (("gathered", trainer), ("every lane", every_lane)):
    step = jax.jit(lambda c, h, k, t=t: t._evaluate(c, h, k, lane_block_map(sharding)))
    out[name] = jax.device_get(step(carry, hp, ks))
(c1, m1), (c2, m2) = out["gathered"], out["every lane"]
assert list(m1["expert_retrained"]) == [0, 1, 1, 0], m1["expert_retrained"]
for a, b in zip(jax.tree.leaves((c1, m1)), jax.tree.leaves((c2, m2)), strict=True):
    if np.issubdtype(a.dtype, np.floating):  # one lane trained alone: its dots round apart
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    else:
        np.testing.assert_array_equal(a, b)
changed = jax.tree.map(lambda a, b: bool((a != b).any()), c1.synergy.expert_params,
                       carry.synergy.expert_params)
assert any(jax.tree.leaves(changed))
print("OK")
"""


# A subprocess of its own (2 CPU devices). What it combines stays checked in the default set:
# the gathered retraining on one device (the sweep's lanes against each method alone, above)
# and the lane blocks over several devices (tests/test_distributed.py, 4 devices).
@pytest.mark.slow
def test_expert_retraining_in_the_growing_lanes_alone_equals_every_lane():
    """On 2 devices, a block of lanes retrains the expert only in as many lanes as grow in any
    block (here 1 of 2): the carry and metrics equal those of retraining in every lane and
    keeping it where due (to float rounding: a vmap of one lane compiles other dots)."""
    import os
    import subprocess

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", RETRAIN_ON_TWO_DEVICES],
        capture_output=True,
        text=True,
        env=env,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert out.returncode == 0 and out.stdout.strip().endswith("OK"), out.stderr[-3000:]


def test_sweep_rejects_configs_that_differ_in_the_program():
    with pytest.raises(ValueError, match="n_envs"):
        run_sweep({"a": BASE, "b": BASE.replace(n_envs=16)}, write=False)
    with pytest.raises(ValueError, match="entry name"):
        run_sweep({"a/b": BASE}, write=False)


def test_trajectory_figure_draws_each_run(tmp_path):
    """The river's trajectory figure from two policies on the state river (a short flight)."""
    import jax.numpy as jnp

    import synjax
    from synjax.experiment import Spec, trajectory_figure, trajectory_paths

    env, params = synjax.make("River-v0", obs_mode="state")
    spec = Spec(
        name="t",
        title="River",
        env_id="River-v0",
        base={},
        paper={},
        trajectory_methods=("ppo_static_bc", "ppo_dynamic_bc"),
    )
    n_logits = int(np.sum(env.action_space(params).nvec))
    forward = jnp.zeros(n_logits).at[jnp.array([1, 4, 6, 10])].set(5.0)
    policies = {
        name: (lambda obs: jnp.broadcast_to(forward, (obs.shape[0], n_logits)))
        for name in spec.trajectory_methods
    }
    paths = trajectory_paths(spec, policies, env, params, 30, jax.random.PRNGKey(0))
    assert list(paths) == list(spec.trajectory_methods)
    assert all(len(p) == 2 and p[0].shape[1] == 2 and 1 <= len(p[0]) <= 30 for p in paths.values())
    trajectory_figure(spec, paths, env, tmp_path, star_every=10)
    assert (tmp_path / "trajectories.png").stat().st_size > 10_000
