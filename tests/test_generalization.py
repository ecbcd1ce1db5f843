"""The generalization experiment (`synjax.experiment.generalization`): its command line, its
evaluation envs, its tables and figure from made-up results (fast), and a tiny `state` run
end to end with a resume (slow)."""

from __future__ import annotations

import json
import runpy
import signal
import threading
from pathlib import Path

import pytest

import synjax
from synjax.experiment import generalization as gen
from synjax.experiment import protocol
from synjax.registry import parse_env_options
from synjax.runner import RunInterrupted


def test_quick_and_full_fill_the_defaults_left_out():
    full = gen.parse(["--obs", "state"])
    assert (full.n_rivers, full.seeds, full.steps, full.episodes) == (
        (1, 10, 100, 1000),
        3,
        140_000,
        100,
    )
    assert full.out == "results/generalization_state" and full.demos == "scripted"
    quick = gen.parse(["--obs", "state", "--quick", "--n-rivers", "10", "3", "--seeds", "2"])
    assert (quick.n_rivers, quick.seeds, quick.steps, quick.episodes) == ((3, 10), 2, 10_240, 5)
    assert quick.out == "results/generalization_state_quick"


@pytest.mark.parametrize(
    "bad, named",
    [
        (["--n-rivers", "0", "10"], "--n-rivers 0 10: expected distinct counts"),
        (["--n-rivers", "10", "10"], "--n-rivers 10 10: expected distinct counts"),
        (["--n-rivers", "1000001"], "--n-rivers 1000001: expected distinct counts"),
        (["--episodes", "0"], "--episodes 0: expected at least 1"),
        (["--seeds", "0"], "--seeds 0: expected at least 1"),
        (["--steps", "-5"], "--steps -5: expected at least 1"),
    ],
)
def test_a_bad_value_is_one_line_and_writes_nothing(tmp_path, capsys, bad, named):
    out = tmp_path / "out"
    assert gen.main(["--obs", "state", *bad, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {named}") and err.count("\n") == 1, err
    assert not out.exists()


def test_latent_observations_need_an_encoder_folder(tmp_path, capsys):
    missing = tmp_path / "no-encoder"
    assert gen.main(["--encoder", str(missing), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith(f"error: --encoder {missing}: no such encoder folder")
        and err.count("\n") == 1
    )


@pytest.mark.skipif(
    threading.current_thread() is not threading.main_thread(),
    reason="signal handlers are the main thread's",
)
@pytest.mark.parametrize("experiment", ["generalization", "protocol"])
def test_sigterm_stops_an_experiment_in_one_line_that_says_how_to_go_on(
    tmp_path, capsys, monkeypatch, experiment
):
    def stopped_by_sigterm(*args):
        signal.raise_signal(signal.SIGTERM)  # as `kill` would, while the experiment runs
        raise AssertionError("SIGTERM did not stop the experiment")

    before = signal.getsignal(signal.SIGTERM)
    if experiment == "generalization":
        monkeypatch.setattr(gen, "_main", stopped_by_sigterm)
        code = gen.main(["--obs", "state", "--quick", "--out", str(tmp_path / "out")])
    else:
        monkeypatch.setattr(protocol, "_run_experiment", stopped_by_sigterm)
        code = protocol.run_experiment(None, None)
    err = capsys.readouterr().err
    assert code == 130
    assert err == "interrupted: the same command with --resume goes on from there\n", err
    assert signal.getsignal(signal.SIGTERM) is before  # the caller's handler is back


def test_an_interrupted_program_names_its_checkpoint():
    at = RunInterrupted(Path("out/n1"), 40, 137)
    assert protocol.interrupted_line(at) == (
        "interrupted: out/n1 is as at its checkpoint after 40 of 137 updates; the same "
        "command with --resume goes on from there"
    )
    none_yet = protocol.interrupted_line(RunInterrupted(Path("out/n1"), None, 137))
    assert none_yet.startswith("interrupted: out/n1 has no checkpoint yet; the same command")


def test_evaluation_envs_spread_a_bank_over_at_most_its_episodes(tmp_path):
    unity = tmp_path / "unity.json"
    state = gen.eval_envs(("obs_mode=state",), 1000, 100, str(unity))
    by_key = {e.key: e for e in state}
    assert list(by_key) == ["test", "test_randomized", "heldout", "river_v0", "unity", "train"]
    assert by_key["test"].env_kwargs == ("obs_mode=state", "n_rivers=100", "split=test")
    assert by_key["train"].env_kwargs == ("obs_mode=state", "n_rivers=100", "split=train")
    assert "no camera" in by_key["test_randomized"].skipped
    assert by_key["unity"].skipped == f"{unity} not found"
    unity.write_text("{}")
    latent = ("obs_mode=latent", "encoder_path=enc")
    few = {e.key: e for e in gen.eval_envs(latent, 3, 10, str(unity))}
    assert all(e.skipped is None for e in few.values())
    assert few["test_randomized"].env_kwargs == (
        *latent,
        "n_rivers=10",
        "split=test",
        "randomize=true",
    )
    assert few["train"].env_kwargs == (*latent, "n_rivers=3", "split=train")
    assert few["unity"].env_kwargs == (*latent, f"river_path={unity}")


def test_a_generator_family_trains_and_adds_its_own_test_rivers(tmp_path):
    family = gen.generator_option('{"width_m": [4, 9], "min_bend_radius_m": 6}')
    assert family == '{"min_bend_radius_m":6,"width_m":[4,9]}'
    spec = gen.spec_for("state", "enc", 10, family)
    assert f"generator={family}" in spec.env_kwargs and "split=train" in spec.env_kwargs
    envs = {e.key: e for e in gen.eval_envs(("obs_mode=state",), 10, 100, "x", family)}
    assert list(envs)[-2:] == ["train", "test_family"]
    assert envs["train"].env_kwargs[-1] == f"generator={family}"
    assert envs["test_family"].env_kwargs == (
        "obs_mode=state",
        "n_rivers=100",
        "split=test",
        f"generator={family}",
    )
    assert not any("generator" in k for k in envs["test"].env_kwargs)  # the goals' rivers
    env, params = synjax.make("River-procgen-v0", **parse_env_options(spec.env_kwargs))
    assert env.n_rivers == 10


# Checked once the CPU is split: under pytest the backend has often started already.
@pytest.mark.filterwarnings("ignore:.*lanes could use .* CPU devices")
@pytest.mark.parametrize(
    "bad, named",
    [
        ("{width_m: 3}", "--generator {width_m: 3}: not JSON"),
        ("[4, 9]", "--generator [4, 9]: expected a JSON object of GeneratorConfig fields"),
        ('{"widths": [4, 9]}', "--generator: generator = {'widths': [4, 9]}:"),
        ('{"width_m": [9, 4]}', "--generator: GeneratorConfig.width_m = 9 4:"),
    ],
)
def test_a_bad_generator_is_one_line_and_writes_nothing(tmp_path, capsys, bad, named):
    out = tmp_path / "out"
    assert gen.main(["--obs", "state", "--generator", bad, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {named}") and err.count("\n") == 1, err
    assert not out.exists()


def test_spec_trains_on_the_bank_with_randomized_looks_from_the_camera():
    latent = gen.spec_for("latent", "enc", 10)
    assert latent.env_id == "River-procgen-v0"
    assert latent.env_kwargs[-3:] == ("n_rivers=10", "split=train", "randomize=true")
    assert "randomize=true" not in gen.spec_for("state", "", 10).env_kwargs


def _stats(mean: float, laps: float) -> dict:
    return {
        "mean": mean,
        "median": mean + 1,
        "p20": mean - 1,
        "lap_rate": laps,
        "mean_length": 300.0,
        "seed": 0,
        "wall_s": 1.0,
    }


def fake_summary(tmp_path: Path) -> dict:
    """Results of N in {1, 10}: every policy scores 9 (90% laps) on the training rivers and
    `7 + N / 10 + lane index` (laps as much in tenths) on the test rivers."""
    envs = gen.eval_envs(("obs_mode=state",), 1, 10, str(tmp_path / "none.json"))
    summary = {
        "obs": "state",
        "encoder": None,
        "n_rivers": [1, 10],
        "seeds": 1,
        "steps": 10_240,
        "episodes": 10,
        "quick": True,
        "command": "python experiments/generalization.py --quick --obs state",
        "wall_time_s": 600.0,
        "envs": {},
        "programs": {},
        "evaluations": {},
    }
    for n in (1, 10):
        summary["envs"][str(n)] = [e.__dict__ for e in envs]
        table = {}
        for i, lane in enumerate(gen.LANES):
            test = 7 + n / 10 + i
            cells = {"train": _stats(9.0, 0.9), "test": _stats(test, test / 10)}
            cells |= {k: _stats(5.0, 0.5) for k in ("heldout", "river_v0")}
            table[lane] = {w: dict(cells) for w in gen.WEIGHTS}
        summary["evaluations"][str(n)] = table
        summary["programs"][str(n)] = {
            "folder": f"out/n{n}",
            "lanes": 4,
            "train_wall_s": 100.0,
            "compile_s": 50.0,
            "steps_per_s": 1000.0,
            "evaluation_s": 40.0,
            "evaluation_play_s": 40.0,
            "training": {lane: {"return_final": (1.5, 0.1)} for lane in gen.LANES},
        }
    summary["gap"] = gen.train_test_gap(summary["evaluations"])
    return summary


def test_table_gap_and_figure_from_made_up_results(tmp_path):
    summary = fake_summary(tmp_path)
    gap = summary["gap"]["10"]["ppo_static_bc"]["final"]  # 9 - (7 + 1 + 1), 0.9 - 0.9
    assert gap["mean"] == pytest.approx(0.0) and gap["lap_rate"] == pytest.approx(0.0)
    assert summary["gap"]["1"]["ppo"]["best"]["mean"] == pytest.approx(1.9)
    gen.write_results(summary, tmp_path)
    md = (tmp_path / "results.md").read_text()
    assert md.startswith(
        "# Generalization (state observations): 4 methods x N in {1, 10} training rivers x 1 seed x 10,240 env steps (QUICK)"
    )
    assert "| PPO | best | 7.10 / 8.10 / 6.10 / 71% | 8.00 / 9.00 / 7.00 / 80% |" in md
    assert "| PPO+DynamicBC, advantage + returns | final | 10.10 / 11.10 / 9.10 / 101% |" in md
    assert "| PPO | best | +1.90 (+19) | +1.00 (+10) |" in md  # train - test
    assert "Not evaluated: state observations have no camera" in md
    assert "Not evaluated: " + str(tmp_path / "none.json") + " not found." in md
    assert "training 200 s and evaluations 80 s" in md
    assert (tmp_path / "lap_rate.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp_path / "results.json").read_text()) == json.loads(json.dumps(summary))


def test_a_resume_with_some_n_keeps_the_others_of_the_same_settings(tmp_path):
    """`--resume --n-rivers 10` over results of N in {1, 10} keeps N = 1's programs,
    evaluations and envs; results of other settings are refused by name."""
    earlier = fake_summary(tmp_path)
    keys = ("obs", "encoder", "seeds", "steps", "episodes", "quick")
    fresh = {k: earlier[k] for k in keys} | {"n_rivers": [10], "seed": 0, "generator": None}
    fresh |= {"envs": {}, "programs": {}, "evaluations": {}}
    summary = json.loads(json.dumps(fresh))
    gen.carry_programs(earlier, summary, tmp_path)
    assert summary["n_rivers"] == [1, 10]
    assert summary["evaluations"] == {"1": earlier["evaluations"]["1"]}
    assert summary["programs"] == {"1": {"command": earlier["command"], **earlier["programs"]["1"]}}
    assert summary["envs"] == {"1": earlier["envs"]["1"]}
    every = json.loads(json.dumps(fresh)) | {"n_rivers": [1, 10]}
    gen.carry_programs(earlier, every, tmp_path)  # runs every N again: nothing carried
    assert every["evaluations"] == {} and every["n_rivers"] == [1, 10]
    other = json.loads(json.dumps(fresh)) | {"steps": 20_480}
    with pytest.raises(ValueError) as e:
        gen.carry_programs(earlier, other, tmp_path)
    assert str(e.value) == (
        f"--resume: {tmp_path / 'results.json'} holds N = 1 with steps 10240, not 20480; "
        "give another --out"
    )


# Under pytest the backend has often started already (other tests), with one CPU device.
@pytest.mark.filterwarnings("ignore:.*lanes could use .* CPU devices")
@pytest.mark.filterwarnings("ignore:Mean of empty slice")  # 5,120 steps: none after 10k
@pytest.mark.slow  # two programs and 80 evaluations: about 7 minutes on 2 loaded cores
def test_a_tiny_state_run_end_to_end_and_resumed(tmp_path, capsys):
    """N in {1, 2}, one seed, 5 updates, 2 episodes per env: every program, evaluation file,
    table and figure; `--resume` retrains nothing and plays nothing again."""
    out = tmp_path / "gen"
    argv = "--obs state --n-rivers 1 2 --seeds 1 --steps 5120 --episodes 2".split()
    argv += ["--out", str(out), "--compile-cache", str(tmp_path / "xla")]
    assert gen.main(argv) == 0
    files = sorted((out / "n2" / "evaluations").iterdir())
    assert len(files) == len(gen.LANES) * len(gen.WEIGHTS) * 5  # no randomized looks on state
    first = json.loads((out / "results.json").read_text())
    report = json.loads((out / "n1" / "evaluations" / "ppo.best.test.json").read_text())
    assert report["env"]["env_kwargs"] == ["obs_mode=state", "n_rivers=2", "split=test"]
    assert first["evaluations"]["1"]["ppo"]["best"]["test"]["mean"] == report["rows"][-1]["mean"]
    md = (out / "results.md").read_text()
    assert "## Train - test gap" in md and (out / "lap_rate.png").is_file()
    # each evaluated policy alone, which plays its report's episodes again
    shared = sorted(p.name for p in (out / "n1" / "policies").iterdir())
    assert shared == sorted(f"{lane}.{w}" for lane in gen.LANES for w in gen.WEIGHTS)
    from synjax.evaluate import evaluate_saved
    from synjax.runner.policies import read_policy

    alone = read_policy(out / "n1" / "policies" / "ppo.best")
    again = evaluate_saved(alone, "River-procgen-v0", report["env"]["env_kwargs"], n_episodes=2)
    assert again["returns"] == report["returns"]
    stamps = {p: p.stat().st_mtime_ns for p in files}
    assert gen.main([*argv, "--resume"]) == 0
    assert {p: p.stat().st_mtime_ns for p in files} == stamps
    again = json.loads((out / "results.json").read_text())
    assert again["evaluations"] == first["evaluations"]
    assert again["programs"]["2"]["steps_per_s"] == first["programs"]["2"]["steps_per_s"]
    # every seed (here one) from the checkpoints: the peak seed's cell again
    seeds = runpy.run_path(str(Path(__file__).parents[1] / "experiments/generalization_seeds.py"))
    assert seeds["main"]([str(out), "--n-rivers", "1", "--envs", "test", "heldout"]) == 0
    cell = json.loads((out / "seeds.json").read_text())["1"]["ppo"]["final"]["heldout"]
    assert cell["seeds"][0]["mean"] == first["evaluations"]["1"]["ppo"]["final"]["heldout"]["mean"]
    assert cell["mean_se"] is None and cell["peak_seed"] == 0
    i = argv.index("--n-rivers")
    one = argv[: i + 2] + argv[i + 3 :]  # N = 1 alone: N = 2 stays in the results
    assert gen.main([*one, "--resume"]) == 0
    kept = json.loads((out / "results.json").read_text())
    assert kept["n_rivers"] == [1, 2] and kept["evaluations"] == first["evaluations"]
    assert "| N = 1 | N = 2 |" in (out / "results.md").read_text()
    other = [a if a != "5120" else "6144" for a in argv]  # another budget: not this sweep
    capsys.readouterr()
    assert gen.main([*other, "--resume"]) == 2
    assert "holds a sweep of other configurations; drop --resume" in capsys.readouterr().err
