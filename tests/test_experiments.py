"""The experiment scripts that run in seconds, end to end in a process of their own:
`experiments/river_bc_budget.py` and the argument checks of it and of
`experiments/river_rgb_expert_keys.py`; and the synergy experiments' options (the
CliffCircular experiment, `synjax.experiment.cliff_circular`, on a few updates)."""

from __future__ import annotations

import ast
import json
import re
import runpy
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from synjax.experiment import cliff_circular
from synjax.runner import read_metrics_csv

ROOT = Path(__file__).resolve().parents[1]


def script(name: str, *args: str) -> subprocess.CompletedProcess:
    """`python experiments/<name>.py ARGS` from the repository's root."""
    command = [sys.executable, str(ROOT / "experiments" / f"{name}.py"), *args]
    return subprocess.run(command, capture_output=True, text=True, cwd=ROOT)


@pytest.mark.slow  # about 50 s: the script end to end (its argument checks below stay fast)
def test_river_bc_budget_writes_one_row_per_budget(tmp_path):
    out = tmp_path / "budget"
    args = [*"--widths 8 --epochs 1 3 --n-eval 3 --eval-steps 20".split(), "--out", str(out)]
    done = script("river_bc_budget", *args)
    assert done.returncode == 0, done.stderr[-3000:]
    saved = json.loads((out / "results.json").read_text())
    rows = saved["rows"]
    assert saved["total_wall_time_s"] > 0
    assert [(r["hidden"], r["epochs"]) for r in rows] == [([8, 8], 1), ([8, 8], 3)]
    for r in rows:
        for k in ("fit_accuracy", "heldout_accuracy", "accuracy"):
            assert 0.0 <= r[k] <= 1.0
        for mode in ("greedy", "sampled"):
            assert 0 <= r[f"eval_{mode}_laps"] <= 3
            assert 0 < r[f"eval_{mode}_length"] <= 20
    md = (out / "results.md").read_text()
    assert md.count("| (8, 8) |") == 2
    assert "python experiments/river_bc_budget.py --widths 8" in md
    lines = md.splitlines()
    assert sum(ln.startswith("total wall time: ") and ln.endswith(" s") for ln in lines) == 1


@pytest.mark.parametrize("bad", [["--epochs", "0"], ["--widths", "-4"], ["--n-eval", "0"]])
def test_river_bc_budget_rejects_bad_values(bad):
    done = script("river_bc_budget", *bad)
    assert done.returncode == 2 and bad[0] in done.stderr.splitlines()[-1], done.stderr


@pytest.mark.parametrize("keys", [["3", "1"], ["-1", "2"], ["2", "2"]])
def test_river_rgb_expert_keys_rejects_an_empty_or_negative_range(keys):
    done = script("river_rgb_expert_keys", "--keys", *keys)
    assert done.returncode == 2, done.stderr
    last = done.stderr.splitlines()[-1]
    assert last.endswith(f"error: --keys {keys[0]} {keys[1]}: expected 0 <= FIRST < END"), last


def test_experiment_chunk_updates_is_kept_on_resume(tmp_path, capsys):
    """`--chunk-updates` sets the updates between checkpoints; a resumed sweep keeps its own
    without the flag and refuses another value, naming both."""
    out = tmp_path / "cliff"
    args = "--methods ppo --seeds 1 --steps 2048 --train-only --no-compile-cache".split()
    args += ["--out", str(out)]
    assert cliff_circular.main([*args, "--chunk-updates", "1"]) == 0
    saved = json.loads((out / "sweep.json").read_text())["configs"]["ppo"]
    assert saved["chunk_updates"] == 1
    assert sorted(p.name for p in (out / "checkpoints").iterdir() if p.name.isdigit()) == ["1", "2"]
    assert cliff_circular.main([*args, "--resume"]) == 0  # the sweep's 1, not the default 10
    capsys.readouterr()
    assert cliff_circular.main([*args, "--resume", "--chunk-updates", "2"]) == 2
    assert re.fullmatch(
        r"error: --chunk-updates 2: .* chunks of 1 updates.*\n", capsys.readouterr().err
    )


# Under pytest the backend has often started already (other tests), with one CPU device.
@pytest.mark.filterwarnings("ignore:.*lanes could use .* CPU devices")
@pytest.mark.slow  # two experiment pieces end to end (about a minute); the refusals stay fast
def test_pieces_of_an_experiment_merge_into_one(tmp_path, capsys):
    """Two one-seed pieces (`--seed-offset 0` and `1`) joined with `--merge`: the seeds side by
    side, the best weights those of the piece whose evaluation peaked, the wall times summed;
    pieces of other configurations or with a gap between their seeds are refused."""
    common = "--seeds 1 --steps 10240 --no-argmax --methods ppo_dynamic_bc".split()
    common += ["--compile-cache", str(tmp_path / "xla")]
    pieces = [tmp_path / f"seeds{k}" for k in (0, 1)]
    for k, piece in enumerate(pieces):
        assert cliff_circular.main([*common, "--seed-offset", str(k), "--out", str(piece)]) == 0
    out = tmp_path / "merged"
    assert cliff_circular.main(["--merge", *map(str, reversed(pieces)), "--out", str(out)]) == 0
    saved = json.loads((out / "results.json").read_text())
    parts = [json.loads((p / "results.json").read_text()) for p in pieces]
    assert saved["seeds"] == {"offset": 0, "count": 2} and saved["config"]["n_seeds"] == 2
    assert saved["total_wall_time_s"] == pytest.approx(sum(p["total_wall_time_s"] for p in parts))
    assert saved["w3_switched"]["ppo_dynamic_bc"] == [
        p["w3_switched"]["ppo_dynamic_bc"][0] for p in parts
    ]
    for label, f in saved["final_eval"].items():
        evals = [p["final_eval"][label]["best_eval_during_training"] for p in parts]
        k = int(np.argmax(evals))
        assert f["seed"] == k and f["greedy"] == parts[k]["final_eval"][label]["greedy"], label
    final = [
        read_metrics_csv(p / "ppo_dynamic_bc" / "metrics.csv")["mean_return"][0, -1] for p in pieces
    ]
    assert saved["rows"]["ppo_dynamic_bc"]["return_final"][0] == pytest.approx(np.mean(final))
    md = (out / "results.md").read_text()
    assert "2 seeds" in md and "Trained in 2 pieces" in md and (out / "curves.png").exists()
    capsys.readouterr()
    assert cliff_circular.main(["--merge", str(pieces[1]), "--out", str(tmp_path / "m2")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --merge: ") and "start at seed 0" in err and err.count("\n") == 1
    other = tmp_path / "other"  # seed 1 of another learning rate
    shutil.copytree(pieces[1], other)
    sweep = json.loads((other / "sweep.json").read_text())
    sweep["configs"]["ppo_dynamic_bc"]["lr"] *= 2
    (other / "sweep.json").write_text(json.dumps(sweep))
    m3 = ["--merge", str(pieces[0]), str(other), "--out", str(tmp_path / "m3")]
    assert cliff_circular.main(m3) == 2
    err = capsys.readouterr().err
    assert "other configurations" in err and "Traceback" not in err and err.count("\n") == 1


def test_the_cliff_circular_script_runs_the_package_experiment(tmp_path):
    """`experiments/cliff_circular.py` (which benchmarks/experiment_time.py runs) is the
    package's experiment: a mistake in its arguments is one line and status 2."""
    done = script("cliff_circular", "--merge", str(tmp_path), "--out", str(tmp_path / "out"))
    assert done.returncode == 2, done.stderr[-3000:]
    assert done.stderr.startswith(f"error: --merge {tmp_path}: expected a piece's")
    assert done.stderr.count("\n") == 1 and list(tmp_path.iterdir()) == []


def test_river_and_next_steps_refuse_a_folder_without_results(tmp_path, capsys):
    """Their `--merge` and `--replot` read finished results: an empty folder is one line."""
    from synjax.experiment import next_steps, river

    out = str(tmp_path / "out")
    assert river.main(["--obs", "state", "--merge", str(tmp_path), "--out", out]) == 2
    assert capsys.readouterr().err.startswith(f"error: --merge {tmp_path}: expected a piece's")
    assert next_steps.main(["--replot", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (
        f"error: --replot: no results.json in {tmp_path} (run the experiment there first)\n"
    )
    assert list(tmp_path.iterdir()) == []


def test_no_script_imports_a_sibling_and_no_test_touches_sys_path():
    """What the experiments share lives in the package: a script under experiments/ imports
    none of the others, and no test reaches them through `sys.path`."""
    scripts = {p.stem for p in (ROOT / "experiments").glob("*.py")}
    siblings = []
    for path in (ROOT / "experiments").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            siblings += [f"{path.name}: {n}" for n in names if n.split(".")[0] in scripts]
    assert not siblings, siblings
    touching = [p.name for p in (ROOT / "tests").rglob("*.py") if "sys.path" in p.read_text()]
    assert touching == [Path(__file__).name], touching  # this test's own words only


def test_river_bends_compares_the_families_bends_in_one_table(capsys):
    main = runpy.run_path(str(ROOT / "experiments" / "river_bends.py"))["main"]  # in-process
    family = '{"meander_amplitude_m": [6, 24], "meander_waves": [4, 10], "n_control_points": [40, 52], "min_bend_radius_m": 6, "bank_margin_m": 0}'
    assert main(["--seeds", "3", "--generator", family]) == 0
    out = capsys.readouterr().out
    rows = {line.split(" | ")[0].lstrip("| "): line for line in out.splitlines()}
    assert "River-heldout-v0" in rows and "River-v0" in rows
    tightest = lambda name: float(rows[name].split(" | ")[1].split()[0])  # noqa: E731
    default = next(r for r in rows if r.startswith("default family (3 rivers"))
    other = next(r for r in rows if r.startswith("--generator family (3 rivers"))
    assert tightest("River-heldout-v0") == 6.2
    assert tightest(other) < tightest(default)  # the meanders it allows bend tighter
    assert main(["--generator", '{"width_m": [9, 4]}']) == 2
    assert capsys.readouterr().err.startswith("error: GeneratorConfig.width_m = 9 4")


def test_river_bends_places_each_unlapped_episode_in_one_reach(capsys):
    main = runpy.run_path(str(ROOT / "experiments" / "river_bends.py"))["main"]
    policy = ROOT / "docs/results/generalization_state/n1/policies/ppo.best"  # a state policy
    argv = ["--policy", str(policy), "--env-kwargs", "obs_mode=state", "--episodes", "8"]
    assert main([*argv, "--max-steps", "120", "--reaches", "5"]) == 0
    lines = capsys.readouterr().out.splitlines()
    unlapped = int(lines[1].split(" of ")[0])
    rows = [line.split(" | ") for line in lines if line.startswith("| ") and "to" in line[:12]]
    assert len(rows) == 5 and sum(int(r[1]) for r in rows) == unlapped
    assert unlapped == 8  # 120 steps are too few for a lap of River-heldout-v0's 383 m
    whys = " ".join(r[-1] for r in rows)
    assert "max_steps" in whys and "bridge at 30 m" in " ".join(r[-2] for r in rows)
