"""The experiment scripts that run in seconds: `experiments/river_bc_budget.py` (and the
argument checks of `experiments/river_rgb_expert_keys.py`), and the
synergy experiments' options (`experiments/cliff_circular.py` on a few updates)."""

from __future__ import annotations

import json
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import cliff_circular  # noqa: E402
import river_bc_budget  # noqa: E402
import river_rgb_expert_keys  # noqa: E402

from synjax.runner import read_metrics_csv  # noqa: E402


@pytest.mark.slow  # about 50 s: the script end to end (its argument checks below stay fast)
def test_river_bc_budget_writes_one_row_per_budget(tmp_path):
    out = tmp_path / "budget"
    args = ["--widths", "8", "--epochs", "1", "3", "--n-eval", "3", "--eval-steps", "20",
            "--out", str(out)]  # fmt: skip
    assert river_bc_budget.main(args) == 0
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
    assert sum(line.startswith("total wall time: ") and line.endswith(" s")
               for line in md.splitlines()) == 1  # fmt: skip


@pytest.mark.parametrize("bad", [["--epochs", "0"], ["--widths", "-4"], ["--n-eval", "0"]])
def test_river_bc_budget_rejects_bad_values(bad, capsys):
    with pytest.raises(SystemExit):
        river_bc_budget.main(bad)
    assert bad[0] in capsys.readouterr().err


@pytest.mark.parametrize("keys", [["3", "1"], ["-1", "2"], ["2", "2"]])
def test_river_rgb_expert_keys_rejects_an_empty_or_negative_range(keys, capsys):
    with pytest.raises(SystemExit):
        river_rgb_expert_keys.main(["--keys", *keys])
    assert f"--keys {keys[0]} {keys[1]}" in capsys.readouterr().err


def test_experiment_chunk_updates_is_kept_on_resume(tmp_path, capsys):
    """`--chunk-updates` sets the updates between checkpoints; a resumed sweep keeps its own
    without the flag and refuses another value, naming both."""
    out = tmp_path / "cliff"
    args = ["--methods", "ppo", "--seeds", "1", "--steps", "2048", "--train-only",
            "--no-compile-cache", "--out", str(out)]  # fmt: skip
    assert cliff_circular.main([*args, "--chunk-updates", "1"]) == 0
    saved = json.loads((out / "sweep.json").read_text())["configs"]["ppo"]
    assert saved["chunk_updates"] == 1
    assert sorted(p.name for p in (out / "checkpoints").iterdir() if p.name.isdigit()) == ["1", "2"]
    assert cliff_circular.main([*args, "--resume"]) == 0  # the sweep's 1, not the default 10
    capsys.readouterr()
    assert cliff_circular.main([*args, "--resume", "--chunk-updates", "2"]) == 2
    assert re.fullmatch(r"error: --chunk-updates 2: .* chunks of 1 updates.*\n", capsys.readouterr().err)


# Under pytest the backend has often started already (other tests), with one CPU device.
@pytest.mark.filterwarnings("ignore:.*lanes could use .* CPU devices")
def test_pieces_of_an_experiment_merge_into_one(tmp_path, capsys):
    """Two one-seed pieces (`--seed-offset 0` and `1`) joined with `--merge`: the seeds side by
    side, the best weights those of the piece whose evaluation peaked, the wall times summed;
    pieces of other configurations or with a gap between their seeds are refused."""
    common = ["--seeds", "1", "--steps", "10240", "--no-argmax", "--compile-cache", str(tmp_path / "xla")]
    pieces = [tmp_path / f"seeds{k}" for k in (0, 1)]
    for k, piece in enumerate(pieces):
        assert cliff_circular.main([*common, "--seed-offset", str(k), "--out", str(piece)]) == 0
    out = tmp_path / "merged"
    assert cliff_circular.main(["--merge", *map(str, reversed(pieces)), "--out", str(out)]) == 0
    saved = json.loads((out / "results.json").read_text())
    parts = [json.loads((p / "results.json").read_text()) for p in pieces]
    assert saved["seeds"] == {"offset": 0, "count": 2} and saved["config"]["n_seeds"] == 2
    assert saved["total_wall_time_s"] == pytest.approx(sum(p["total_wall_time_s"] for p in parts))
    assert saved["w3_switched"]["ppo_dynamic_bc"] == [p["w3_switched"]["ppo_dynamic_bc"][0] for p in parts]
    for label, f in saved["final_eval"].items():
        evals = [p["final_eval"][label]["best_eval_during_training"] for p in parts]
        k = int(np.argmax(evals))
        assert f["seed"] == k and f["greedy"] == parts[k]["final_eval"][label]["greedy"], label
    ppo = [read_metrics_csv(p / "ppo" / "metrics.csv")["mean_return"][0, -1] for p in pieces]
    assert saved["rows"]["ppo"]["return_final"][0] == pytest.approx(np.mean(ppo))
    md = (out / "results.md").read_text()
    assert "2 seeds" in md and "Trained in 2 pieces" in md and (out / "curves.png").exists()
    capsys.readouterr()
    assert cliff_circular.main(["--merge", str(pieces[1]), "--out", str(tmp_path / "m2")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --merge: ") and "start at seed 0" in err and err.count("\n") == 1
    other = tmp_path / "other"  # seed 1 of another learning rate
    shutil.copytree(pieces[1], other)
    sweep = json.loads((other / "sweep.json").read_text())
    sweep["configs"]["ppo"]["lr"] *= 2
    (other / "sweep.json").write_text(json.dumps(sweep))
    assert cliff_circular.main(["--merge", str(pieces[0]), str(other), "--out", str(tmp_path / "m3")]) == 2
    err = capsys.readouterr().err
    assert "other configurations" in err and "Traceback" not in err and err.count("\n") == 1
