"""`--log tensorboard wandb`: metrics.csv's scalars in TensorBoard event files and an offline W&B
run, read back from their files; each row once over a resume; bad names and missing libraries
in one line."""

from __future__ import annotations

import json
import shutil
import struct
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from small_run import STEP, TINY

from synjax.agents.config import TrainConfig, config_from_json
from synjax.runner import read_metrics_csv, run
from synjax.train import _merge_log_flags
from synjax.train import main as train_main


@pytest.fixture
def libraries(monkeypatch):
    """Both libraries (the test extra installs them), W&B offline whatever the caller's
    environment says."""
    pytest.importorskip("tensorboardX")
    pytest.importorskip("wandb")
    for name in ("WANDB_MODE", "WANDB_PROJECT", "WANDB_DIR", "WANDB_RUN_ID", "WANDB_RESUME"):
        monkeypatch.delenv(name, raising=False)


# --- reading the files back ------------------------------------------------------------------
def tensorboard_scalars(lane_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar in a TensorBoard run's event files: TFRecords (length, masked CRC-32C of
    it, an `Event` proto, its masked CRC-32C), read with tensorboardX's own CRC and protos."""
    from tensorboardX.proto.event_pb2 import Event
    from tensorboardX.record_writer import masked_crc32c

    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(lane_dir.glob("events.out.tfevents.*")):
        data, pos = path.read_bytes(), 0
        while pos < len(data):
            header = data[pos : pos + 8]
            (n,) = struct.unpack("<Q", header)
            assert struct.unpack("<I", data[pos + 8 : pos + 12])[0] == masked_crc32c(header)
            body = data[pos + 12 : pos + 12 + n]
            assert struct.unpack("<I", data[pos + 12 + n : pos + 16 + n])[0] == masked_crc32c(body)
            pos += 16 + n
            event = Event.FromString(body)
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((event.step, v.simple_value))
    return out


def wandb_history(path: Path) -> list[tuple[int, dict[str, float]]]:
    """The history rows of an offline W&B run's `.wandb` file (W&B's record log: a 7-byte
    header, then 32 KiB blocks of records, each a CRC-32 over its type and data, a length, a
    type byte (1 whole, 2 first, 3 middle, 4 last part), its part of a `Record` proto)."""
    from wandb.proto.wandb_internal_pb2 import Record

    data = path.read_bytes()
    assert struct.unpack("<4sHB", data[:7]) == (b":W&B", 0xBEE1, 0)
    rows, pos, parts = [], 7, b""
    while pos + 7 <= len(data):
        left = 32768 - pos % 32768
        crc, n, kind = struct.unpack("<IHB", data[pos : pos + 7])
        if left < 7 or kind == 0:  # a block's zero padding
            pos += left
            continue
        part = data[pos + 7 : pos + 7 + n]
        assert zlib.crc32(part, zlib.crc32(bytes([kind]))) == crc
        pos, parts = pos + 7 + n, parts + part
        if kind in (1, 4):
            record = Record.FromString(parts)
            parts = b""
            if record.WhichOneof("record_type") == "history":
                items = record.history.item  # a key with "/" is a nested_key's parts
                items = {i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in items}
                rows.append((record.history.step.num, items))
    return rows


def csv_scalars(run_dir: Path) -> dict[str, dict[str, list[tuple[int, float]]]]:
    """metrics.csv as the loggers should give it: lane -> column -> (env steps, value), NaN
    left out (and a column of NaN alone), values as float32 (TensorBoard's precision)."""
    m = read_metrics_csv(run_dir / "metrics.csv")
    out = {}
    for s in range(len(m["env_steps"])):
        columns = {
            k: [(STEP * (u + 1), float(np.float32(x))) for u, x in enumerate(v[s]) if x == x]
            for k, v in m.items()
        }
        out[f"seed{s}"] = {k: points for k, points in columns.items() if points}
    return out


def check_tensorboard(run_dir: Path) -> None:
    expected = csv_scalars(run_dir)
    for lane, columns in expected.items():
        files = list((run_dir / "tensorboard" / lane).glob("events.out.tfevents.*"))
        assert len(files) == 1, files  # an earlier sitting's file is gone
        assert tensorboard_scalars(run_dir / "tensorboard" / lane) == columns


def check_wandb(run_dir: Path, sittings: int) -> None:
    """Every metrics.csv row once over the offline runs of every sitting, all one W&B run."""
    run_id = json.loads((run_dir / "wandb_run.json").read_text())["id"]
    folders = sorted((run_dir / "wandb").glob(f"offline-run-*-{run_id}"))
    assert len(folders) == sittings, folders
    rows = [r for f in folders for r in wandb_history(f / f"run-{run_id}.wandb")]
    steps = [step for step, _ in rows]
    assert steps == sorted(set(steps)), steps  # each step once, in order
    logged = {k: v for _, items in rows for k, v in items.items() if not k.startswith("_")}
    expected = csv_scalars(run_dir)
    assert {k.split("/")[0] for k in logged} == set(expected)
    for lane, columns in expected.items():
        for column, points in columns.items():
            key = f"{lane}/{column}"
            got = [(step, items[key]) for step, items in rows if key in items]
            assert [(s, float(np.float32(v))) for s, v in got] == points, column


# --- the loggers over a run and its resumes --------------------------------------------------
def test_tensorboard_and_wandb_hold_metrics_csv_once_over_a_resume(tmp_path, libraries):
    d = tmp_path / "run"
    run(TrainConfig(**TINY, log=("tensorboard", "wandb"), run_dir=str(d)))
    check_tensorboard(d)
    check_wandb(d, sittings=1)
    # The last checkpoint gone: the resume replays updates 3 and 4, which both have logged. Its
    # log differs (in order): a resume may change it.
    shutil.rmtree(d / "checkpoints" / "4")
    run(resume=d, changes={"log": ("wandb", "tensorboard")})
    assert json.loads((d / "config.json").read_text())["log"] == ["wandb", "tensorboard"]
    check_tensorboard(d)
    check_wandb(d, sittings=2)


@pytest.mark.slow
def test_a_resume_may_drop_a_logger(tmp_path, libraries):
    d = tmp_path / "run"
    run(TrainConfig(**TINY, log=("tensorboard", "wandb"), run_dir=str(d)))
    kept = (d / "wandb_run.json").read_text()
    run(resume=d, changes={"total_steps": 6 * STEP, "log": ("tensorboard",)})
    check_tensorboard(d)  # updates 1 to 6
    assert (d / "wandb_run.json").read_text() == kept
    assert len(list((d / "wandb").glob("offline-run-*"))) == 1


@pytest.mark.slow
def test_a_sweep_logs_each_configuration_under_its_name(tmp_path, libraries):
    from synjax.runner import run_sweep

    d = tmp_path / "sweep"
    base = TrainConfig(**TINY, log=("tensorboard", "wandb"))
    run_sweep({"a": base, "b": base.replace(lr=1e-3, n_seeds=1)}, run_dir=d)
    for name, n in (("a", 2), ("b", 1)):
        expected = csv_scalars(d / name)
        for s in range(n):
            assert (
                tensorboard_scalars(d / "tensorboard" / name / f"seed{s}") == expected[f"seed{s}"]
            )
    run_id = json.loads((d / "wandb_run.json").read_text())["id"]
    (folder,) = (d / "wandb").glob(f"offline-run-*-{run_id}")
    keys = {k for _, items in wandb_history(folder / f"run-{run_id}.wandb") for k in items}
    lanes = {k.rsplit("/", 1)[0] for k in keys if not k.startswith("_")}
    assert lanes == {"a/seed0", "a/seed1", "b/seed0"}


# --- the flag --------------------------------------------------------------------------------
def test_log_takes_several_names_repeated_or_comma_separated():
    import tyro

    for args in (
        ["--log", "tensorboard", "wandb"],
        ["--log", "tensorboard", "--log", "wandb"],
        ["--log=tensorboard,wandb"],
        ["--log", "tensorboard,wandb", "--log", "tensorboard"],
    ):
        config = tyro.cli(TrainConfig, args=_merge_log_flags(args))
        assert config.loggers == ("tensorboard", "wandb"), args
    assert tyro.cli(TrainConfig, args=_merge_log_flags(["--log"])).loggers == ()


def test_a_run_from_before_log_resumes_without_loggers(capsys):
    old = json.loads(TrainConfig(**TINY).to_json())
    del old["log"]
    assert config_from_json(json.dumps(old), "config.json").log == ()
    assert capsys.readouterr().err == (
        "warning: config.json: no log (written before synjax had it): taking its default, (), "
        "no logger besides metrics.csv\n"
    )


def test_a_bad_logger_name_is_one_line(tmp_path, capsys):
    d = tmp_path / "never"
    args = ["--log", "tensorboard,tensorbord", "--run-dir", str(d), "--devices", "1"]
    assert train_main(args) == 2
    assert capsys.readouterr().err == (
        "error: config.log = ('tensorboard,tensorbord',): expected logger names among "
        "('tensorboard', 'wandb') ('tensorbord' is none of them)\n"
    )
    assert not d.exists()


@pytest.mark.parametrize("name, package", [("tensorboard", "tensorboardX"), ("wandb", "wandb")])
def test_a_missing_library_names_the_extra(name, package, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, package, None)  # `import` fails, as when not installed
    d = tmp_path / "never"
    args = ["--log", name, "--run-dir", str(d), "--devices", "1", "--no-progress"]
    assert train_main([*args, "--method", "ppo", "--eval-interval", "0"]) == 2
    assert capsys.readouterr().err == (
        f"error: config.log = ('{name}',): {name} needs the {package} package, which is not "
        "installed: pip install 'synjax[log]' (or resume without it: --log alone logs nothing)\n"
    )
    assert not d.exists()


def test_loggers_need_a_run_directory():
    with pytest.raises(ValueError, match=r"config.log = \('wandb',\): the loggers write into"):
        run(TrainConfig(**TINY, log=("wandb",)), write=False)
