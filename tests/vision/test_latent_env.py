"""The `latent` observation mode: a frozen encoder over the River camera, inside jit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.vision import vae
from synjax.vision.latent import LatentEnvParams, LatentObsEnv

TINY = vae.VAEConfig(image_size=16, channels=(4, 8), latent_dim=8)


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory):
    """A random-init tiny encoder saved to disk (the tests don't need the committed one)."""
    path = tmp_path_factory.mktemp("enc") / "tiny"
    vae.save_encoder(path, vae.init_vae(jax.random.key(0), TINY), TINY)
    return path


@pytest.fixture(scope="module")
def latent(encoder_dir):
    return synjax.make("River-v0", obs_mode="latent", encoder_path=str(encoder_dir))


@pytest.fixture(scope="module")
def batch(latent):
    """Four latent resets: (reset function, keys, obs, state)."""
    env, params = latent
    keys = jax.random.split(jax.random.key(1), 4)
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    obs, state = reset(keys, params)
    return reset, keys, obs, state


def test_make_builds_the_wrapper(latent, encoder_dir):
    env, params = latent
    assert isinstance(env, LatentObsEnv) and isinstance(params, LatentEnvParams)
    assert params.inner.obs_mode == "rgb"
    assert (params.inner.img_height, params.inner.img_width) == (16, 16)
    assert env.observation_space(params).shape == (8,)
    assert env.action_space(params).shape == env.inner.action_space(params.inner).shape
    assert env.num_actions == env.inner.num_actions == 81
    assert params.max_steps_in_episode == params.inner.max_steps_in_episode
    assert env.default_params is params
    assert env.renderer is env.inner.renderer  # the inner env's helpers are reachable
    # Overrides pass through to the inner env; a conflicting image size is refused.
    _, p2 = synjax.make(
        "River-v0", obs_mode="latent", encoder_path=encoder_dir, max_steps_in_episode=7, img_size=16
    )
    assert p2.max_steps_in_episode == p2.inner.max_steps_in_episode == 7
    with pytest.raises(ValueError, match="takes 16x16"):
        synjax.make("River-v0", obs_mode="latent", encoder_path=encoder_dir, img_size=32)


def test_missing_encoder_path_raises(tmp_path):
    with pytest.raises(ValueError, match="encoder_path"):  # River-v0's own: the shipped one
        synjax.make("River-heldout-v0", obs_mode="latent")
    with pytest.raises(ValueError, match="does not exist"):
        synjax.make("River-v0", obs_mode="latent", encoder_path=str(tmp_path / "nope"))
    with pytest.raises(ValueError, match="only used with obs_mode='latent'"):
        synjax.make("River-v0", encoder_path=str(tmp_path))


def test_deterministic_jit_vmap_and_equal_to_encoding_the_image(latent, batch):
    env, params = latent
    reset, keys, obs, state = batch
    obs2, _ = reset(keys, params)
    assert obs.shape == (4, 8) and obs.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(obs2))
    assert not np.allclose(obs[0], obs[1])  # different starts, different latents

    # The state is the inner env's (same type, same reset rule), and the obs is the encoder
    # mean of the inner env's image of it.
    inner_state = jax.jit(env.inner.reset_state)(keys[0])
    assert type(state) is type(inner_state)
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(a[0], b), state, inner_state)
    render = jax.jit(jax.vmap(env.render, in_axes=(0, None)))
    want = vae.encode_mean(params.encoder_params, render(state, params), TINY)
    np.testing.assert_allclose(np.asarray(obs), np.asarray(want), rtol=1e-5, atol=1e-6)

    action = jnp.ones((4, 4), jnp.int32).at[:, 2].set(0)  # forward
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    k_step = jax.random.split(jax.random.key(2), 4)
    o1, s1, r1, term1, trunc1, info1 = step(k_step, state, action, params)
    o1b, *_ = step(k_step, state, action, params)
    np.testing.assert_array_equal(np.asarray(o1), np.asarray(o1b))
    assert o1.shape == (4, 8) and info1["final_observation"].shape == (4, 8)
    assert r1.shape == term1.shape == (4,) and "event" in info1
    # The step's observation is the encoding of the inner env's image of the new state.
    images = render(s1, params)
    want = vae.encode_mean(params.encoder_params, images, TINY)
    keep = ~(np.asarray(term1) | np.asarray(trunc1))  # (done ones were auto-reset)
    assert keep.any()
    np.testing.assert_allclose(np.asarray(o1)[keep], np.asarray(want)[keep], rtol=1e-5, atol=1e-6)


def test_encoder_params_are_traced_env_params(latent, batch):
    env, params = latent
    # The encoder's weights are leaves of the env params: swapping them changes the obs.
    n_enc = len(jax.tree.leaves(params.encoder_params))
    assert n_enc > 0 and len(jax.tree.leaves(params)) >= n_enc
    get_obs = jax.jit(env.get_obs)
    state = jax.tree.map(lambda x: x[0], batch[3])
    other = vae.encoder_params(vae.init_vae(jax.random.key(9), TINY))
    obs_a = get_obs(state, params)
    obs_b = get_obs(state, params.replace(encoder_params=other))
    assert obs_a.shape == obs_b.shape == (8,)
    assert not np.allclose(obs_a, obs_b)


@pytest.mark.slow  # compiles the camera and the encoder into the whole trainer (~30 s)
def test_short_latent_training_run_of_ppo_dynamic_bc(latent):
    """Pilot demonstrations in latent mode, the BC expert, PPO and an evaluation that grows the
    dataset: one tiny run compiles and gives finite metrics."""
    from synjax.agents.config import TrainConfig
    from synjax.agents.trainer import make_train
    from synjax.data.river_demonstrator import river_of

    env, params = latent
    assert river_of(env) is env.inner
    c = TrainConfig(
        env_id="River-v0",
        method="ppo_dynamic_bc",
        total_steps=64,
        n_envs=4,
        rollout_steps=32,
        minibatch_size=16,
        update_epochs=1,
        eval_interval=32,
        n_eval_episodes=2,
        eval_max_steps=20,
        n_demo_episodes=4,
        bc_init_epochs=2,
        bc_retrain_epochs=1,
        t_reward=-10.0,
        dataset_capacity=2000,
    )
    trainer = make_train(c, env, params)
    assert trainer.ppo.lazy_final_obs()
    carry, m = jax.jit(trainer)(jax.random.key(0))
    for k in ("policy_loss", "value_loss", "eval_return", "expert_eval_return", "rows_added"):
        assert np.isfinite(np.asarray(m[k])).all(), k
    assert np.asarray(m["rows_added"]).sum() > 0  # t_reward -10: every evaluation row is kept


def test_an_encoder_folder_that_disagrees_with_its_config_is_one_line(encoder_dir, tmp_path):
    """Weights of another latent size than vae_config.json says, or no weights at all: a
    ValueError naming the folder, checked from the checkpoint's metadata (no flax shape error,
    no orbax traceback)."""
    import json
    import shutil

    other = tmp_path / "other"
    shutil.copytree(encoder_dir, other)
    config = json.loads((other / vae.CONFIG_FILE).read_text())
    config["latent_dim"] *= 2
    (other / vae.CONFIG_FILE).write_text(json.dumps(config))
    with pytest.raises(
        ValueError,
        match=rf"{other}: the encoder weights do not match vae_config.json .*latent_dim {config['latent_dim']}\): .* is \(\d+,\) in the weights, \(\d+,\) for that configuration",
    ):
        synjax.make("River-v0", obs_mode="latent", encoder_path=str(other))
    shutil.rmtree(other / vae.ENCODER_DIR)
    with pytest.raises(ValueError, match=rf"no VAE encoder weights at {other}: .* does not exist"):
        synjax.make("River-v0", obs_mode="latent", encoder_path=str(other))
    (other / vae.CONFIG_FILE).write_text("{not json")
    with pytest.raises(ValueError, match=rf"{other / vae.CONFIG_FILE}: not a VAE configuration"):
        vae.load_config(other)


def test_camera_sizes_beyond_the_bound_are_refused():
    for size, message in (
        (100_000, "image sides 100000x100000: expected 8 to 512 pixels"),
        (64.5, "img_size = 64.5: expected an int"),
        (True, "img_size = True: expected an int"),
    ):
        with pytest.raises(ValueError, match=message):
            synjax.make("River-v0", obs_mode="rgb", img_size=size)


def test_a_latent_bank_passes_its_bank_params_to_reset_state_to_river():
    """The wrapper's `reset_state_to_river` hands the bank its own (inner) params, not the
    wrapper's (whose forwarding through `__getattr__` gave the bank the wrong ones)."""
    from synjax.envs.state_obs import StateObsEnv

    class Bank(StateObsEnv):  # records what a start was asked with
        def reset_state_to_river(self, key, params, river):
            return ("start", params, river)

    env = LatentObsEnv(Bank(), TINY)
    params = LatentEnvParams(inner="the bank's params", encoder_params=None)
    assert env.reset_state_to_river(None, params, 1) == ("start", "the bank's params", 1)


@pytest.mark.slow  # builds a 2-river bank's worlds and resets it op by op (about 10 s)
def test_a_latent_bank_starts_on_the_river_asked_for(encoder_dir, tmp_path):
    """`reset_state_to_river` (what `synjax.evaluate` plays a bank with, river by river) takes
    the bank's own params through the wrapper: the start the bank gives alone."""
    from synjax.evaluate import OneRiver, river_count

    env, params = synjax.make(
        "River-procgen-v0",
        n_rivers=2,
        obs_mode="latent",
        encoder_path=str(encoder_dir),
        img_size=16,
        cache_dir=tmp_path,
    )
    key = jax.random.key(3)
    state = env.reset_state_to_river(key, params, 1)
    alone = env.inner.reset_state_to_river(key, params.inner, 1)
    assert river_count(env) == 2 and int(state.river) == 1
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)), state, alone))
    assert int(OneRiver(env, 1).reset_state(key, params).river) == 1
