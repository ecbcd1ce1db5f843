"""River-v0's latent mode defaults to the VAE encoder shipped as package data; other rivers
need an explicit `encoder_path` (the shipped one saw only River-v0's default river)."""

from __future__ import annotations

import re

import pytest

import synjax
from synjax.vision.latent import RIVER_V0_ENCODER


def test_river_v0_latent_uses_the_shipped_encoder():
    assert (RIVER_V0_ENCODER / "vae_config.json").is_file()
    assert RIVER_V0_ENCODER.parent.parent.name == "vision"  # inside the package: in the wheel
    env, params = synjax.make("River-v0", obs_mode="latent")
    assert env.observation_space(params).shape == (128,)
    assert (params.inner.img_height, params.inner.img_width) == (64, 64)


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [("River-heldout-v0", {}), ("River-v0", {"river": "heldout"})],
    ids=["heldout-id", "heldout-river"],
)
def test_other_rivers_need_an_encoder_path(env_id, kwargs):
    message = (
        "obs_mode='latent' for a river other than River-v0's default needs encoder_path='...' "
        f"(a directory written by `python -m synjax.vision.train_vae`; the shipped "
        f"{RIVER_V0_ENCODER} was trained on River-v0's default river)"
    )
    with pytest.raises(ValueError, match=re.escape(message)):
        synjax.make(env_id, obs_mode="latent", **kwargs)
