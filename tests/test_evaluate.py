"""`python -m synjax.evaluate` and `synjax.load_policy`: a run's saved weights read back and
played on fresh episodes, on its own env, on a bank of rivers, and refused on an env whose
spaces are not the policy's (docs/evaluation.md)."""

from __future__ import annotations

import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from small_run import reference_config

import synjax
from synjax.agents.config import TrainConfig
from synjax.agents.evaluation import evaluate_pool
from synjax.agents.networks import ActionSpec, ActorCritic, PolicyNet
from synjax.envs.state_obs import StateObsEnv
from synjax.evaluate import OneRiver, default_env_kwargs, evaluate_saved, main, river_shares
from synjax.runner import run
from synjax.runner.policies import read_policy, save_policy

TOY_BANK = "ToyCliffBank-v0"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The suite's reference run (tests/small_run.py: its program is compiled once a session):
    PPO+DynamicBC, 2 seeds, evaluations after updates 2, 4 and 6, each retraining the expert."""
    d = tmp_path_factory.mktemp("evaluate") / "run"
    return d, run(reference_config(run_dir=str(d)))


def _lane(tree, seed):
    return jax.tree.map(lambda x: np.asarray(x)[seed], tree)


def _equal(a, b) -> bool:
    return all(jax.tree.leaves(jax.tree.map(lambda x, y: np.array_equal(x, y), a, b)))


def test_the_four_saved_policies_are_the_carrys(trained):
    d, res = trained
    c = res.carry
    where = {
        ("final", "agent"): c.ppo.params,
        ("best", "agent"): c.evaluation.best_agent_params,
        ("final", "expert"): c.synergy.expert_params,
        ("best", "expert"): c.synergy.best_expert_params,
    }
    for (weights, policy), params in where.items():
        saved = read_policy(d, weights=weights, policy=policy, seed=1)
        assert saved.seed == 1 and saved.updates == 6
        assert _equal(saved.params, _lane(params, 1)), (weights, policy)
    # each evaluation retrains the expert after it is scored: its final weights are not its best
    assert not _equal(_lane(c.synergy.expert_params, 0), _lane(c.synergy.best_expert_params, 0))
    best = read_policy(d)  # seed "best": the seed whose best evaluation was highest
    assert best.seed == int(np.argmax(np.asarray(c.evaluation.best_agent_return)))
    assert best.best_return == pytest.approx(float(np.max(c.evaluation.best_agent_return)))


def test_a_policy_folder_holds_one_policy_bit_for_bit(trained, tmp_path, capsys):
    d, _ = trained
    saved = read_policy(d, weights="final", policy="expert", seed=1)
    folder = save_policy(saved, tmp_path / "expert")
    assert sorted(p.name for p in folder.iterdir()) == ["params.msgpack", "policy.json"]
    back = read_policy(folder)
    assert _equal(back.params, saved.params)
    assert jax.tree.structure(back.params) == jax.tree.structure(saved.params)
    for field in ("policy", "weights", "seed", "updates", "config", "action_spec", "obs_shape"):
        assert getattr(back, field) == getattr(saved, field), field
    assert back.source == folder and back.network == saved.network
    # what the folder is not is refused by name; what it is, or "best" seed, is accepted
    with pytest.raises(ValueError, match="weights 'best': .* holds one policy, with weights"):
        read_policy(folder, weights="best")
    with pytest.raises(ValueError, match="policy 'agent'"):
        read_policy(folder, policy="agent")
    assert read_policy(folder, weights="final", seed=1).seed == 1
    # the CLI plays it as it plays the run's own
    argv = ["--episodes", "4", "--seed", "2", "--json"]
    assert main([str(folder), *argv, str(tmp_path / "a.json")]) == 0
    run_argv = [str(d), "--weights", "final", "--policy", "expert", "--seed-index", "1"]
    assert main([*run_argv, *argv, str(tmp_path / "b.json")]) == 0
    a, b = (json.loads((tmp_path / f"{x}.json").read_text()) for x in "ab")
    assert a["returns"] == b["returns"] and a["lengths"] == b["lengths"]
    capsys.readouterr()


def _pool(params, network_apply, spec, *, seed, n, greedy):
    """`evaluate_pool` of one policy on CliffCircular, as the CLI is documented to play it."""
    env, env_params = synjax.make("CliffCircular-v0")

    @jax.jit
    def play(params):
        return evaluate_pool(
            jax.random.PRNGKey(seed)[None],
            [(network_apply, jax.tree.map(lambda x: x[None], params))],
            env,
            env_params,
            n_episodes=n,
            max_steps=int(env_params.max_steps_in_episode),
            action_spec=spec,
            greedy=greedy,
            n_slots=n,
        )

    res = play(params)
    return np.asarray(res.returns[0]), np.asarray(res.lengths[0])


def test_the_cli_reports_the_evaluation_pools_episodes(trained, tmp_path, capsys):
    d, res = trained
    cfg = res.config
    spec = ActionSpec((5,), False)
    out = tmp_path / "expert.json"
    argv = [str(d), "--policy", "expert", "--episodes", "8", "--seed", "3", "--json", str(out)]
    assert main(argv) == 0
    report = json.loads(out.read_text())
    seed = int(np.argmax(np.asarray(res.carry.synergy.best_expert_return)))
    net = PolicyNet(spec, tuple(cfg.bc_hidden), cfg.torso)
    params = _lane(res.carry.synergy.best_expert_params, seed)
    returns, lengths = _pool(params, net.apply, spec, seed=3, n=8, greedy=True)
    np.testing.assert_array_equal(report["returns"], returns)
    np.testing.assert_array_equal(report["lengths"], lengths)
    (row,) = report["rows"]
    assert row["episodes"] == 8
    assert row["mean"] == pytest.approx(returns.mean())
    assert row["median"] == pytest.approx(np.median(returns))
    assert row["p20"] == pytest.approx(np.percentile(returns, 20))
    assert row["lap_rate"] == pytest.approx(np.mean(returns >= 20.0 - 1e-4))
    assert row["mean_length"] == pytest.approx(lengths.mean())
    printed = capsys.readouterr().out
    assert f"expert, seed {seed}, best weights (checkpoint after 6 updates" in printed
    assert printed.splitlines()[-1].startswith("CliffCircular-v0 ")
    # the same seed gives the same numbers
    assert main(argv) == 0
    assert json.loads(out.read_text()) == report


@pytest.mark.slow
def test_the_cli_samples_the_final_agent_and_draws_its_first_episode(trained, tmp_path):
    d, res = trained
    spec = ActionSpec((5,), False)
    out, gif = tmp_path / "agent.json", tmp_path / "first.gif"
    argv = [str(d), "--weights", "final", "--seed-index", "0", "--sampled", "--episodes", "8"]
    assert main([*argv, "--json", str(out), "--video", str(gif)]) == 0
    report = json.loads(out.read_text())
    net = ActorCritic(spec, tuple(res.config.hidden), res.config.torso)
    params = _lane(res.carry.ppo.params, 0)
    returns, lengths = _pool(
        params, lambda p, o: net.apply(p, o)[0], spec, seed=0, n=8, greedy=False
    )
    np.testing.assert_array_equal(report["returns"], returns)
    assert report["mode"] == "sampled" and report["policy"]["policy"] == "agent"
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == lengths[0] + 1  # episode 0 again: its start, then each step


def test_load_policy_gives_the_networks_greedy_actions(trained):
    d, res = trained
    cfg = res.carry
    env, env_params = synjax.make("CliffCircular-v0")
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))  # one compile, not one per op
    obs, _ = reset(jax.random.split(jax.random.PRNGKey(0), 6), env_params)
    act = synjax.load_policy(d, policy="expert", weights="best", seed=1)
    net = PolicyNet(ActionSpec((5,), False), tuple(res.config.bc_hidden), res.config.torso)
    logits = np.asarray(jax.jit(net.apply)(_lane(cfg.synergy.best_expert_params, 1), obs))
    np.testing.assert_array_equal(act(obs), np.argmax(logits, -1))
    assert int(act(np.asarray(obs)[2])) == int(np.argmax(logits[2]))  # one observation


@struct.dataclass
class _BankState:
    inner: object
    river: jax.Array

    @property
    def time(self):
        return self.inner.time


class _ToyBank(StateObsEnv):
    """Three CliffCircular 'rivers': river r's episodes end after 3 (r + 1) steps."""

    n_rivers = 3

    def __init__(self):
        super().__init__()
        self.cliff, _ = synjax.make("CliffCircular-v0")

    @property
    def default_params(self):
        return self.cliff.default_params

    def action_space(self, params=None):
        return self.cliff.action_space(params)

    def observation_space(self, params):
        return self.cliff.observation_space(params)

    def reset_state_to_river(self, key, params, river):
        return _BankState(self.cliff.reset_env(key, params)[1], jnp.asarray(river, jnp.int32))

    def reset_state(self, key, params=None):
        return self.reset_state_to_river(key, params, 0)

    def transition(self, key, state, action, params):
        _, inner, reward, terminated, info = self.cliff.step_env(key, state.inner, action, params)
        return state.replace(inner=inner), reward, terminated, info

    def get_obs(self, state, params=None, key=None):
        return self.cliff.get_obs(state.inner, params)

    def is_truncated(self, state, params):
        return state.time >= 3 * (state.river + 1)


@pytest.fixture(scope="module")
def toy_bank():
    synjax.register(TOY_BANK, lambda: (_ToyBank(), _ToyBank().default_params), full_return=20.0)
    yield TOY_BANK
    del synjax.registry._USER_ENVS[TOY_BANK]


def test_a_banks_episodes_are_spread_over_its_rivers(trained, toy_bank):
    assert river_shares(7, 3).tolist() == [3, 2, 2]
    assert river_shares(6, 3).tolist() == [2, 2, 2]
    saved = read_policy(trained[0], weights="final", seed=0)
    with pytest.raises(
        ValueError, match=r"--episodes 2: expected at least one per river of the bank \(3\)"
    ):
        evaluate_saved(saved, TOY_BANK, n_episodes=2)


@pytest.mark.slow
def test_a_bank_is_evaluated_river_by_river(trained, toy_bank):
    d, _ = trained
    saved = read_policy(d, weights="final", seed=0)
    report = evaluate_saved(saved, TOY_BANK, n_episodes=7, seed=5)
    shares = river_shares(7, 3)
    bank, env_params = synjax.make(TOY_BANK)
    for r in range(3):
        res = evaluate_pool(
            jax.random.fold_in(jax.random.PRNGKey(5), r)[None],
            [(saved.apply, jax.tree.map(lambda x: x[None], saved.params))],
            OneRiver(bank, r),
            env_params,
            n_episodes=3,
            max_steps=128,
            action_spec=saved.action_spec,
            greedy=True,
            n_slots=3,
        )
        row = report["rows"][r]
        assert row["river"] == r and row["episodes"] == shares[r]
        mine = np.asarray(report["returns"])[np.asarray(report["rivers"]) == r]
        np.testing.assert_allclose(mine, np.asarray(res.returns[0])[: shares[r]])
        assert max(np.asarray(report["lengths"])[np.asarray(report["rivers"]) == r]) <= 3 * (r + 1)
    over = report["rows"][-1]
    assert over["river"] is None and over["episodes"] == 7
    assert over["mean"] == pytest.approx(np.mean(report["returns"]))


def _error(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    return err


def test_bad_inputs_get_one_line_and_exit_2(trained, tmp_path, capsys):
    d, _ = trained
    assert "no such run directory" in _error([str(tmp_path / "nowhere")], capsys)
    assert "not a run directory" in _error([str(tmp_path)], capsys)
    one = json.loads((d / "config.json").read_text())
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(d / "config.json", bare / "config.json")
    assert "no checkpoints/ directory" in _error([str(bare)], capsys)
    ppo = bare.parent / "ppo"
    ppo.mkdir()
    (ppo / "config.json").write_text(json.dumps({**one, "method": "ppo"}))
    assert "ppo trains no expert" in _error([str(ppo), "--policy", "expert"], capsys)
    assert "no checkpoint after 999 updates" in _error([str(d), "--updates", "999"], capsys)
    assert "--seed-index 7" in _error([str(d), "--seed-index", "7"], capsys)
    err = _error([str(d), "--env-id", "CartPole-v1"], capsys)
    assert "CartPole-v1: observations (4,)" in err and "(25,)" in err
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "sweep.json").write_text(json.dumps({"configs": {"a": one, "b": one}}))
    assert "choose one with --config (a, b)" in _error([str(sweep)], capsys)
    assert "--config c: not a configuration" in _error([str(sweep), "--config", "c"], capsys)
    (sweep / "b").mkdir()  # a configuration's folder: the sweep's checkpoints are looked for
    shutil.copy(d / "config.json", sweep / "b" / "config.json")
    assert f"{sweep}: no checkpoints/ directory" in _error([str(sweep / "b")], capsys)
    merged = tmp_path / "merged"
    merged.mkdir()
    (merged / "results.json").write_text("{}")
    assert "keeps no weights" in _error([str(merged)], capsys)
    err = _error([str(d), "--json", str(tmp_path / "no" / "out.json")], capsys)
    assert "no such directory" in err


def test_an_evaluation_drops_randomized_looks_unless_asked():
    cfg = TrainConfig(env_id="River-v0", env_kwargs=("img_size=32", "randomize=true"))
    assert default_env_kwargs(cfg, "River-v0") == ["img_size=32"]
    assert default_env_kwargs(cfg, "River-heldout-v0") == []
