"""`python -m synjax.vision.train_vae` on a bank of rivers with randomized looks, and the
reconstruction error on test rivers beside it; the frames' poses."""

import json

import jax
import numpy as np
import pytest

import synjax
from synjax.registry import parse_env_options
from synjax.vision.train_vae import collect_frames_and_poses
from synjax.vision.train_vae import main as train_vae_main


def test_each_frame_comes_with_its_reset_states_pose():
    env, params = synjax.make("River-v0", obs_mode="rgb", img_size=16)
    key = jax.random.PRNGKey(5)
    frames, poses = collect_frames_and_poses(key, env, params, 12, chunk=6)
    assert frames.shape == (12, 16, 16, 3) and poses.shape == (12, 2)
    # the same resets in the `state` observation: entries 1 and 2 (lateral, sin heading
    # error), turned round where the drone faces against the river (entry 3, the cosine, < 0)
    state_env, state_params = synjax.make("River-v0", obs_mode="state")
    keys = jax.random.split(key, 12)
    obs = np.asarray(jax.jit(jax.vmap(lambda k: state_env.reset(k, state_params)[0]))(keys))
    backwards = obs[:, 3] < 0
    assert 0 < backwards.sum() < 12  # resets face both ways along the river
    expected = np.where(backwards[:, None], -obs[:, 1:3], obs[:, 1:3])
    np.testing.assert_allclose(np.asarray(poses), expected, atol=1e-6)
    assert np.ptp(np.asarray(poses)[:, 0]) > 0  # the resets' poses differ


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
            "--pose-weight",
            "1.0",
            "--out",
            str(tmp_path / "enc"),
        ]
    )
    written = json.loads((tmp_path / "enc" / "metrics.json").read_text())
    assert written["env_kwargs"]["randomize"] is True
    assert 0 < summary["mse_test_env_frames_mean_latent"] < 0.5
    # the latent's first dims fit to the frames' poses, measured on the test rivers too
    assert written["config"]["pose_weight"] == 1.0 and len(written["pose_labels"]) == 2
    assert 0 < summary["pose_mse_heldout_frames"] < 10 and 0 < summary["pose_mse_test_env_frames"]
    assert (tmp_path / "enc" / "reconstructions.png").is_file()
