"""`python -m synjax.vision.train_vae` on a bank of rivers with randomized looks, and the
reconstruction error on test rivers beside it."""

import json

import pytest

from synjax.registry import parse_env_options
from synjax.vision.train_vae import main as train_vae_main


def test_env_options_are_read_as_json_where_they_parse():
    got = parse_env_options(["n_rivers=3", "randomize=true", "split=test", "x=[1, 2]"])
    assert got == {"n_rivers": 3, "randomize": True, "split": "test", "x": [1, 2]}
    with pytest.raises(ValueError, match="'n_rivers': expected KEY=VALUE"):
        parse_env_options(["n_rivers"])


@pytest.mark.slow
def test_an_encoder_of_a_randomized_bank_reports_its_test_rivers(tmp_path):
    bank = ["n_rivers=2", "river_seed=8", "world_res=1.0", f"cache_dir={tmp_path / 'cache'}"]
    summary = train_vae_main(
        [
            "--env",
            "River-procgen-v0",
            "--env-kwargs",
            *bank,
            "randomize=true",
            "--test-env-kwargs",
            "split=test",
            "n_rivers=1",
            "river_seed=1000000",
            "--n-frames",
            "64",
            "--epochs",
            "1",
            "--out",
            str(tmp_path / "enc"),
        ]
    )
    written = json.loads((tmp_path / "enc" / "metrics.json").read_text())
    assert written["env_kwargs"]["randomize"] is True
    assert 0 < summary["mse_test_env_frames_mean_latent"] < 0.5
    assert (tmp_path / "enc" / "reconstructions.png").is_file()
