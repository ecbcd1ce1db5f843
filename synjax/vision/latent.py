"""The `latent` observation mode: the camera image through a frozen VAE encoder
(`LatentObsEnv`, built by `synjax.make("River-v0", obs_mode="latent", encoder_path=...)`); the
shipped `RIVER_V0_ENCODER` is the default for River-v0's default river only.

Specification/details: docs/vision.md#vision-the-vae-encoder-and-the-latent-observation-mode
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces

from synjax.envs.river import make_river
from synjax.envs.state_obs import StateObsEnv
from synjax.registry import evaluation_params
from synjax.vision.vae import VAEConfig, load_encoder, make_encoder

RIVER_V0_ENCODER = Path(__file__).resolve().parent / "encoders" / "river-v0-64"


@struct.dataclass
class LatentEnvParams(environment.EnvParams):
    """Params of a `LatentObsEnv`: the inner env's (rgb, the VAE's image size) and the
    encoder's variables, traced like any param (no retrace when they change)."""

    inner: Any = None
    encoder_params: Any = None
    max_steps_in_episode: int = 1000

    def for_evaluation(self) -> LatentEnvParams:
        """The params evaluations use: the inner env's (the canonical look)."""
        return self.replace(inner=evaluation_params(self.inner))


class LatentObsEnv(StateObsEnv):
    """An `rgb` `StateObsEnv` (its state this env's) whose observations are the frozen
    encoder's latent mean, float32 (latent_dim,); `step_lazy` renders and encodes once a step."""

    def __init__(
        self,
        inner: StateObsEnv,
        config: VAEConfig,
        params: LatentEnvParams | None = None,
    ):
        super().__init__()
        if not isinstance(inner, StateObsEnv):
            raise TypeError(
                f"LatentObsEnv wraps a StateObsEnv (with transition/reset_state), got "
                f"{type(inner).__name__}"
            )
        self.inner = inner
        self.config = config
        self.encoder = make_encoder(config)
        self._params = params

    def make_params(self, inner_params: Any, encoder_params: Any) -> LatentEnvParams:
        """Params from the inner env's rgb params and the encoder's variables."""
        h, w = inner_params.img_height, inner_params.img_width
        if inner_params.obs_mode != "rgb" or (h, w) != (self.config.image_size,) * 2:
            raise ValueError(
                f"the inner params must be rgb {self.config.image_size}x{self.config.image_size}"
                f" (the encoder's input), got {inner_params.obs_mode} {h}x{w}"
            )
        return LatentEnvParams(
            inner=inner_params,
            encoder_params=encoder_params,
            max_steps_in_episode=inner_params.max_steps_in_episode,
        )

    # -- gymnax interface ---------------------------------------------------------------------

    @property
    def default_params(self) -> LatentEnvParams:
        if self._params is None:
            raise ValueError(
                "this LatentObsEnv was built without params (they hold the encoder): pass the "
                "params from synjax.make(..., obs_mode='latent', encoder_path=...) or make_params"
            )
        return self._params

    @property
    def name(self) -> str:
        return f"Latent[{self.inner.name}]"

    @property
    def num_actions(self) -> int:
        return self.inner.num_actions

    def action_space(self, params: LatentEnvParams | None = None):
        return self.inner.action_space(None if params is None else params.inner)

    def observation_space(self, params: LatentEnvParams | None = None) -> spaces.Box:
        return spaces.Box(-jnp.inf, jnp.inf, (self.config.latent_dim,), jnp.float32)

    def state_space(self, params: LatentEnvParams):
        return self.inner.state_space(params.inner)

    def encode(self, image: jax.Array, params: LatentEnvParams) -> jax.Array:
        """The latent mean of one uint8 image (or a batch `(..., H, W, 3)`)."""
        mean, _ = self.encoder.apply(params.encoder_params, image)
        return jax.lax.stop_gradient(mean.astype(jnp.float32))

    def get_obs(self, state: Any, params: LatentEnvParams | None = None, key=None) -> jax.Array:
        if params is None:
            params = self.default_params
        return self.encode(self.inner.get_obs(state, params.inner), params)

    def reset_state(self, key: jax.Array, params: LatentEnvParams | None = None) -> Any:
        return self.inner.reset_state(key, None if params is None else params.inner)

    def reset_state_to_river(
        self, key: jax.Array, params: LatentEnvParams, river: int | jax.Array
    ) -> Any:
        """On a bank of rivers: a start on river `river` (`RiverBankEnv.reset_state_to_river`
        with the bank's own params; what `synjax.evaluate` plays a bank river by river with)."""
        return self.inner.reset_state_to_river(key, params.inner, river)

    def transition(
        self, key: jax.Array, state: Any, action: jax.Array, params: LatentEnvParams
    ) -> tuple[Any, jax.Array, jax.Array, dict[str, Any]]:
        return self.inner.transition(key, state, action, params.inner)

    def is_terminated(self, state: Any, params: LatentEnvParams) -> jax.Array:
        return self.inner.is_terminated(state, params.inner)

    # -- the inner env's helpers ----------------------------------------------------------------

    def render(self, state: Any, params: LatentEnvParams) -> jax.Array:
        """The camera image (uint8 (H, W, 3)) the encoder sees."""
        return self.inner.render(state, params.inner)

    def __getattr__(self, name: str) -> Any:
        # everything else (renderer, world, river, ...) is the inner env's
        if name in ("inner", "_params", "config", "encoder"):  # not set yet (copy / unpickle)
            raise AttributeError(name)
        return getattr(self.inner, name)


def make_latent(
    make_inner, encoder_path: str | Path | None, **kwargs: Any
) -> tuple[LatentObsEnv, LatentEnvParams]:
    """`make_inner(obs_mode="rgb", img_height=S, img_width=S, **kwargs)` wrapped in a
    `LatentObsEnv` with the encoder at `encoder_path` (S its image size; None: the shipped
    `RIVER_V0_ENCODER`, for River-v0's default river only)."""
    if encoder_path is None:
        other = kwargs.get("river", "default") != "default" or kwargs.get("river_path") is not None
        if other or make_inner is not make_river:  # a river file, a bank of generated rivers
            raise ValueError(
                "obs_mode='latent' for a river other than River-v0's default needs "
                "encoder_path='...' (a directory written by `python -m synjax.vision.train_vae`; "
                f"the shipped {RIVER_V0_ENCODER} was trained on River-v0's default river)"
            )
        encoder_path = RIVER_V0_ENCODER
    path = Path(encoder_path)
    if not path.is_dir():
        raise ValueError(f"encoder_path {str(path)!r} does not exist or is not a directory")
    encoder_params, config = load_encoder(path)
    s = config.image_size
    kwargs.pop("obs_mode", None)
    size = kwargs.pop("img_size", None)
    for name, v in (
        ("img_size", size),
        ("img_height", kwargs.get("img_height")),
        ("img_width", kwargs.get("img_width")),
    ):
        if v is not None and int(v) != s:
            raise ValueError(f"{name}={v} but the encoder at {str(path)!r} takes {s}x{s} images")
    kwargs.update(img_height=s, img_width=s)
    inner, inner_params = make_inner(obs_mode="rgb", **kwargs)
    env = LatentObsEnv(inner, config)
    env._params = env.make_params(inner_params, encoder_params)
    return env, env._params
