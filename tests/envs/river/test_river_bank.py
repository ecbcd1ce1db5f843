"""River-procgen-v0, a bank of generated rivers: each river steps exactly as it does alone."""

import dataclasses
import functools
import os
import re
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.envs.history import HistoryWrapper
from synjax.envs.river import bank, bank_river_count, generate, make_bank_river, make_river_bank
from synjax.envs.river.env import EnvParams, RiverEnv
from synjax.envs.river.follower import follower_action
from synjax.envs.river.looks import draw_look, look_ranges
from synjax.envs.river.pilot import pilot_action

SEED0 = 8  # seeds 8, 9, 10: N = 179, 157 (the shortest), 232 (the longest, no bridges)
N_RIVERS = 3
STEPS = 48
IMG = 16
RES = 1.0


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("river_bank")


@pytest.fixture(scope="module")
def state_bank(cache):
    return synjax.make(
        "River-procgen-v0",
        n_rivers=N_RIVERS,
        river_seed=SEED0,
        obs_mode="state",
        cache_dir=cache,
    )


@pytest.fixture(scope="module")
def rgb_bank(cache):
    """Seeds 9 and 10: the shortest and the longest river of the state bank (1 m cells)."""
    kwargs = dict(n_rivers=2, river_seed=SEED0 + 1, img_size=IMG, world_res=RES)
    return synjax.make("River-procgen-v0", **kwargs, cache_dir=cache)


@pytest.fixture(scope="module")
def alone():
    """Each river of the state bank alone (`make_bank_river`, the teleop's): the tests below
    check that the bank steps it bit for bit."""
    kwargs = dict(n_rivers=N_RIVERS, river_seed=SEED0, world_res=RES, obs_mode="state")
    return {i: make_bank_river(i, **kwargs)[0] for i in range(N_RIVERS)}


def _policy(env, params, scripted):
    """Random keys, mostly forward; with `scripted` the follower and the pilot, and a random
    key one step in five: long episodes with progress, and every kind of ending."""

    def act(key, state):
        k_which, k_pilot, k_rand = jax.random.split(key, 3)
        rand = jax.random.randint(k_rand, (4,), 0, 3)
        which = jax.random.randint(k_which, (), 0, 10)
        if not scripted:
            return jnp.where(which < 7, rand.at[2].set(0), rand)
        steer = jnp.where(
            which < 4,
            pilot_action(k_pilot, state, env, params),
            follower_action(env, state, params=params),
        )
        return jnp.where(which < 8, steer, rand)

    return act


def _rollout(env, params, state, key, scripted=False):
    """`STEPS` steps without auto-reset: per step the action, obs, reward, end, event, and the
    state's fields."""
    act = _policy(env, params, scripted)

    def body(s, k):
        k_act, k_step = jax.random.split(k)
        a = act(k_act, s)
        obs, s2, r, term, info = env.step_env(k_step, s, a, params)
        return s2, (a, obs, r, term, info["event"], info["visited"], s2)

    return jax.lax.scan(body, state, jax.random.split(key, STEPS))[1]


def _same_state(bank_state, alone_state, n):
    for name in ("pos", "alt", "yaw", "progressed", "last_pair", "idle", "time"):
        np.testing.assert_array_equal(getattr(bank_state, name), getattr(alone_state, name))
    v = np.asarray(bank_state.visited)
    np.testing.assert_array_equal(v[..., :n], alone_state.visited)
    assert v[..., n:].all()  # the padding: credited from the start


def _same_run(got_start, got, start, ref, n, scripted):
    _same_state(got_start, start, n)
    for b, a in zip(got[:6], ref[:6], strict=True):
        np.testing.assert_array_equal(b, a)
    _same_state(got[6], ref[6], n)
    assert (got[2] > 0).sum() > (10 if scripted else 2)  # progress was made


def _alone_run(single, key, scripted):
    """From the river alone's `reset_state(key)`, `STEPS` steps (one compiled program)."""
    sp = EnvParams(obs_mode="state")

    def run():
        start = single.reset_state(key, sp)
        return start, _rollout(single, sp, start, key, scripted)

    return jax.jit(run)()


def test_the_shortest_river_steps_as_alone(state_bank, alone):
    """A reset whose key draws the shortest river (the most padding), then the observations,
    rewards, endings, events and states of its steps (random keys, mostly forward): bit for
    bit those of the river alone, from its reset on the key's second split."""
    env, params = state_bank
    key = next(k for k in jax.random.split(jax.random.PRNGKey(0), 9) if _picks(k) == 1)

    def run():
        start = env.reset_state(key, params)
        return start, _rollout(env, params, start, jax.random.split(key)[1], False)

    got_start, got = jax.jit(run)()
    assert int(got_start.river) == 1 and (np.asarray(got[6].river) == 1).all()
    start, ref = _alone_run(alone[1], jax.random.split(key)[1], False)
    _same_run(got_start, got, start, ref, alone[1].n_segments, False)
    assert env.name == f"RiverBank[3 rivers, seeds {SEED0}-{SEED0 + 2}]"


def _picks(key):
    return int(bank.pick_river(jax.random.split(key)[0], N_RIVERS))


@pytest.mark.slow
def test_every_river_steps_as_alone_with_the_follower_and_pilot(state_bank, alone):
    """`reset_state_to_river` on each river, then the scripted follower and pilot (reading
    their river from the bank) and random keys: the same as alone, actions included."""
    env, params = state_bank
    key = jax.random.PRNGKey(3)

    def on_bank(i):
        start = env.reset_state_to_river(key, params, i)
        return start, _rollout(env, params, start, key, True)

    bank_run = jax.jit(jax.vmap(on_bank))(jnp.arange(N_RIVERS))
    for i in range(N_RIVERS):
        got_start, got = jax.tree.map(lambda a, i=i: np.asarray(a)[i], bank_run)
        assert int(got_start.river) == i
        start, ref = _alone_run(alone[i], key, True)
        _same_run(got_start, got, start, ref, alone[i].n_segments, True)


def _frames(render, make, river):
    """Camera frames from poses along a river's centreline (every 20th point, 2 to 12 m)."""
    p = river.points[::20, [0, 2]]
    yaws = np.degrees(np.arctan2(*river.tangents[::20, [0, 2]].T))
    alts = np.linspace(2.0, 12.0, len(p))
    states = [make(x, z, a, y) for (x, z), a, y in zip(p, alts, yaws, strict=True)]
    states = jax.tree.map(lambda *v: jnp.stack(v), *states)
    return np.asarray(jax.jit(jax.vmap(render))(states))


def _check_render(rgb_bank, alone, i):
    env, params = rgb_bank
    single, sp = alone[i], EnvParams(img_height=IMG, img_width=IMG)
    make = functools.partial(env.make_state, params, i - 1)  # the rgb bank starts at seed 9
    got = _frames(lambda s: env.render(s, params), make, single.river)
    ref = _frames(functools.partial(single.render, params=sp), single.make_state, single.river)
    np.testing.assert_array_equal(got, ref)
    assert got.std() > 10


def _reads(renderer, x, z, o, dx, dy, dz):
    return (
        renderer.height_nearest(x, z),
        renderer.height_bilinear(x, z),
        renderer.height_bilinear_packed(x, z),
        *renderer.colour_at(x, z),
        *renderer._boxes_hit(o, dx, dy, dz),
    )


def _check_reads(rgb_bank, alone, i):
    env, params = rgb_bank
    single = alone[i]
    x0, x1, z0, z1 = single.world.extent
    rng = np.random.default_rng(i)
    xz = rng.uniform([x0 - 9, z0 - 9], [x1 + 9, z1 + 9], (2000, 2)).astype(np.float32)
    o = single.river.points[::40] + np.array([0.0, 6.0, 0.0])  # cameras over the river
    rays = single.renderer._ray_components(jnp.zeros(len(o)), 8, 8)
    args = (xz[:, 0], xz[:, 1], jnp.asarray(o, jnp.float32), *rays)
    state = env.make_state(params, i - 1, 0.0, 0.0, 3.0, 0.0)  # the rgb bank starts at seed 9
    got = jax.jit(lambda s, *a: _reads(env.river_env(s, params).renderer, *a))(state, *args)
    ref = jax.jit(functools.partial(_reads, single.renderer))(*args)
    for g, r in zip(got, ref, strict=True):
        np.testing.assert_array_equal(g, r)
    assert np.isfinite(np.asarray(ref[5])).any() == bool(single.river.bridges)


def test_the_second_world_reads_as_alone(rgb_bank, alone):
    """The camera's lookups in the bank's rasters laid end to end (heights nearest, bilinear
    and 16-bit, colours, water) over the second river's world (its cells after the first's)
    and past its edges, and its bridge hits (the river is bridgeless: every box slot of its
    frame is padding): bit for bit the river alone's. The frames: the slow tests."""
    _check_reads(rgb_bank, alone, 2)


@pytest.mark.slow
def test_the_first_world_reads_as_alone(rgb_bank, alone):
    _check_reads(rgb_bank, alone, 1)


@pytest.mark.slow
def test_the_shortest_river_renders_as_alone(rgb_bank, alone):
    """The camera, bit for bit, on the river with the most padding."""
    _check_render(rgb_bank, alone, 1)


@pytest.mark.slow
def test_the_bridgeless_river_renders_as_alone(rgb_bank, alone):
    """The longest river, without bridges: every box slot of its camera frame is padding."""
    _check_render(rgb_bank, alone, 2)


@pytest.mark.slow
def test_a_look_renders_on_the_bank_as_alone(rgb_bank, alone):
    """A randomized look (`randomize=True`) on the bank's river with bridges, bit for bit the
    river alone's in the same look."""
    env, params = rgb_bank
    single, sp = alone[1], EnvParams(img_height=IMG, img_width=IMG)
    look = draw_look(jax.random.PRNGKey(1), look_ranges())

    def in_look(make):
        return lambda *pose: make(*pose).replace(look=look)

    bank_make = in_look(functools.partial(env.make_state, params, 0))
    got = _frames(lambda s: env.render(s, params), bank_make, single.river)
    render_alone = functools.partial(single.render, params=sp)
    ref = _frames(render_alone, in_look(single.make_state), single.river)
    np.testing.assert_array_equal(got, ref)
    plain = _frames(render_alone, single.make_state, single.river)
    assert np.abs(got.astype(int) - plain).mean() > 1  # the look is there


@pytest.mark.slow
def test_each_river_steps_as_alone_in_rgb(rgb_bank, alone):
    env, params = rgb_bank
    key = jax.random.PRNGKey(5)
    single, sp = alone[1], EnvParams(img_height=IMG, img_width=IMG)
    obs, state = jax.jit(lambda k: env.reset_to_river(k, params, 0))(key)
    obs1, state1 = jax.jit(lambda k: single.reset(k, sp))(key)
    np.testing.assert_array_equal(obs, obs1)

    def run(step, p):
        def body(s, k):
            ka, ks = jax.random.split(k)
            a = jax.random.randint(ka, (4,), 0, 3).at[2].set(0)  # forward, mostly in the river
            o, s2, r, term, trunc, info = step(ks, s, a, p)
            return s2, (o, r, term, info["event"])

        return jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(key, 12))[1])

    got = run(env.step_lazy, params)(state)
    ref = run(single.step_lazy, sp)(state1)
    end = int(np.argmax(np.asarray(ref[2]))) if np.asarray(ref[2]).any() else 12
    assert end >= 3
    np.testing.assert_array_equal(np.asarray(got[0])[:end], np.asarray(ref[0])[:end])
    for b, a in zip(got[1:], ref[1:], strict=True):
        np.testing.assert_array_equal(np.asarray(b)[: end + 1], np.asarray(a)[: end + 1])


def test_reset_picks_uniformly():
    """The draw of a reset's river (its key's first split: `pick_river`) is uniform."""
    keys = jax.random.split(jax.random.PRNGKey(0), 600)
    rivers = np.asarray(jax.jit(jax.vmap(lambda k: bank.pick_river(k, N_RIVERS)))(keys))
    counts = np.bincount(rivers, minlength=N_RIVERS)
    assert counts.sum() == 600 and counts.min() > 160, counts


def test_cache_round_trip_and_a_corrupt_entry_is_rebuilt(tmp_path):
    kwargs = dict(n_rivers=2, river_seed=3, obs_mode="state", cache_dir=tmp_path)
    env, params = bank.make_river_bank(**kwargs)
    (entry,) = tmp_path.glob("*.rules.npz")
    _, again = bank.make_river_bank(**kwargs)
    for a, b in zip(jax.tree.leaves(params.bank), jax.tree.leaves(again.bank), strict=True):
        np.testing.assert_array_equal(a, b)
    good = entry.read_bytes()
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF
    for damaged in (good[: len(good) // 2], bytes(flipped), b"not a zip file"):
        entry.write_bytes(damaged)
        with pytest.warns(UserWarning, match="unusable"):
            _, rebuilt = bank.make_river_bank(**kwargs)
        np.testing.assert_array_equal(rebuilt.bank.rules.p_xz, params.bank.rules.p_xz)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            bank.make_river_bank(**kwargs)  # rewritten whole: loads without a word
    assert not list(tmp_path.glob("*.tmp"))
    # Another configuration is another entry.
    bank.make_river_bank(**kwargs, generator={"bridges": (1, 1)})
    assert len(list(tmp_path.glob("*.rules.npz"))) == 2


def test_a_bank_too_large_is_refused_before_it_is_built(tmp_path, monkeypatch):
    monkeypatch.setattr(bank, "available_memory", lambda: 64 * 2**20)
    monkeypatch.setattr(bank, "SIZE_SAMPLE", 2)
    with pytest.raises(MemoryError, match=r"a bank of 1000 rivers needs about .* GiB .* rasters"):
        bank.make_river_bank(n_rivers=1000, cache_dir=tmp_path)
    assert not list(tmp_path.iterdir())


def test_the_split(monkeypatch):
    assert bank.bank_seeds(16, None, "train") == (0, 16)
    assert bank.bank_seeds(100, None, "test") == (bank.TEST_SEED0, 100)
    for n, seed, split in (
        (5, 999_998, "train"),
        (101, None, "test"),
        (1, 5, "test"),
        (0, None, "train"),
    ):
        with pytest.raises(ValueError, match="n_rivers"):
            bank.bank_seeds(n, seed, split)
    with pytest.raises(ValueError, match="split"):
        bank.bank_seeds(1, None, "val")
    with pytest.raises(ValueError, match="unknown River parameter"):
        synjax.make("River-procgen-v0", n_rivers=1, river_seeds=3)
    assert bank.bank_range(None, None, "test") == (bank.TEST_SEED0, bank.N_TEST_RIVERS)
    assert bank.bank_range(None, 7, "train") == (7, bank.DEFAULT_RIVERS)
    # A bad generator is one line naming it, for the bank and for one of its rivers alone.
    for make in (make_river_bank, functools.partial(make_bank_river, 0)):
        with pytest.raises(ValueError, match=r"generator = \{'widht': 3\}: .*'widht'"):
            make(n_rivers=2, generator={"widht": 3}, obs_mode="state", cache_dir=False)
        with pytest.raises(ValueError, match="generator = 3: expected a GeneratorConfig or a dict"):
            make(n_rivers=2, generator=3, obs_mode="state", cache_dir=False)


@pytest.mark.slow
def test_history_wrapper_and_gymnasium_on_a_bank(state_bank, cache):
    env, params = state_bank
    wrapped = HistoryWrapper(env, params, obs_k=2, action_k=1)
    obs, state = wrapped.reset(jax.random.PRNGKey(0), params)
    obs, state, *_ = wrapped.step(jax.random.PRNGKey(1), state, jnp.array([1, 1, 0, 1]), params)
    assert obs.shape == (2 * 12 + 12,)
    gym = pytest.importorskip("synjax.gymnasium")
    kwargs = dict(n_rivers=N_RIVERS, river_seed=SEED0, obs_mode="state", cache_dir=cache)
    envs = gym.make_vec("River-procgen-v0", num_envs=2, **kwargs)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (2, 12)
    obs, rewards, *_ = envs.step(np.zeros((2, 4), np.int64))
    assert obs.shape == (2, 12) and rewards.shape == (2,)
    envs.reset(seed=0, options={"river": [2, 1]})  # one river per env (or one for all)
    assert np.asarray(envs.states.river).tolist() == [2, 1]
    envs.reset(options={"river": 0})
    assert np.asarray(envs.states.river).tolist() == [0, 0]
    with pytest.raises(ValueError, match=r"a sequence of 2 such ints \(one per env\)"):
        envs.reset(options={"river": [0, 1, 2]})
    envs.close()


def test_latent_needs_an_encoder_trained_for_the_bank(cache):
    """The shipped encoder was trained on River-v0's default river: a bank names its own."""
    with pytest.raises(ValueError, match="encoder_path"):
        synjax.make("River-procgen-v0", n_rivers=1, obs_mode="latent", cache_dir=cache)


@pytest.mark.slow
def test_latent_mode_on_a_bank(cache):
    """The latent mode runs on a bank (here with River-v0's encoder, whose 64 x 64 input it
    takes; its latents mean little on other rivers)."""
    from synjax.vision.latent import RIVER_V0_ENCODER

    env, params = synjax.make(
        "River-procgen-v0",
        n_rivers=2,
        obs_mode="latent",
        encoder_path=RIVER_V0_ENCODER,
        cache_dir=cache,
    )
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
    step = jax.jit(env.step_lazy)
    obs2, state2, *_ = step(jax.random.PRNGKey(1), state, jnp.array([1, 1, 0, 1]), params)
    assert obs.shape == obs2.shape == env.observation_space(params).shape
    assert np.isfinite(np.asarray(obs2)).all() and int(state2.river) == int(state.river)
    gym = pytest.importorskip("synjax.gymnasium")
    kwargs = dict(n_rivers=2, obs_mode="latent", encoder_path=RIVER_V0_ENCODER, cache_dir=cache)
    adapter = gym.make("River-procgen-v0", **kwargs)
    obs, _ = adapter.reset(seed=0, options={"river": 1})
    assert obs.shape == adapter.observation_space.shape and int(adapter.state.river) == 1


def test_gymnasium_reset_picks_the_river_and_refuses_a_bad_one(cache):
    """`reset(options={"river": i})` starts river i (and stays on it); without options a reset
    draws as the env does; a bad index or option is one error naming it; a state bank offers
    no render mode (it builds no world). `make_vec` and rendering: the slow tests below."""
    gym = pytest.importorskip("synjax.gymnasium")
    kwargs = dict(n_rivers=N_RIVERS, river_seed=SEED0, obs_mode="state", cache_dir=cache)
    env = gym.make("River-procgen-v0", **kwargs)
    for river in (2, 0, 1):
        obs, _ = env.reset(seed=river, options={"river": river})
        assert int(env.state.river) == river and obs.shape == (12,)
        env.step(np.array([1, 1, 2, 1]))
        assert int(env.state.river) == river
    drawn = set()
    for seed in range(8):
        env.reset(seed=seed)
        drawn.add(int(env.state.river))
    assert len(drawn) >= 2, drawn
    for bad in (3, -1, True, 1.0, [1]):
        with pytest.raises(ValueError, match=re.escape(f"reset option river={bad!r} for River")):
            env.reset(options={"river": bad})
    with pytest.raises(
        ValueError, match=r"expected None, \{\} or \{'river': k\}, k an int in 0..2"
    ):
        env.reset(options={"rivers": 1})
    with pytest.raises(ValueError, match="expected None .it has no frame to render"):
        gym.make("River-procgen-v0", render_mode="rgb_array", **kwargs)


@pytest.mark.slow
def test_gymnasium_renders_a_bank_river(rgb_bank, cache):
    """On an rgb bank `render()` is the camera frame of the chosen river's state."""
    gym = pytest.importorskip("synjax.gymnasium")
    env_, params = rgb_bank
    kwargs = dict(n_rivers=2, river_seed=SEED0 + 1, img_size=IMG, world_res=RES)
    env = gym.make("River-procgen-v0", render_mode="rgb_array", **kwargs, cache_dir=cache)
    env.reset(seed=0, options={"river": 1})
    assert int(env.state.river) == 1
    frame = env.render()
    assert frame.shape == (IMG, IMG, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame, np.asarray(jax.jit(env_.render)(env.state, params)))


def test_a_bank_river_alone_is_the_banks_and_its_file(state_bank, tmp_path):
    """`make_bank_river(i, **bank options)` (what the teleop flies) is river i of the bank,
    with the bank's params less the bank, and the river its generated file loads as; a bad
    index names the range."""
    from synjax.teleop.session import make_teleop_env

    env, params = state_bank
    options = dict(n_rivers=N_RIVERS, river_seed=SEED0, obs_mode="state", max_steps_in_episode=77)
    single, sp = make_bank_river(1, **options)
    assert isinstance(single, RiverEnv) and single.name == f"River[{env.names[1]}]"
    want = dataclasses.replace(params, max_steps_in_episode=77)
    for f in dataclasses.fields(EnvParams):
        assert getattr(sp, f.name) == getattr(want, f.name), f.name
    assert bank_river_count(**options) == N_RIVERS
    assert bank_river_count(split="test") == bank.N_TEST_RIVERS
    path = tmp_path / "r.json"
    generate.write_river_file(generate.generate_river_data(env.seeds[1]), path)
    from_file, _ = synjax.make("River-file-v0", river_path=path, obs_mode="state")
    assert from_file.name == single.name
    np.testing.assert_array_equal(from_file.river.points, single.river.points)
    kind, (teleop_env, _) = make_teleop_env(
        "River-procgen-v0", river="1", env_kwargs=dict(n_rivers=N_RIVERS, river_seed=SEED0)
    )
    assert kind == "river" and teleop_env.name == single.name
    for bad in (3, -1, True, 1.5):
        with pytest.raises(ValueError, match=rf"river = {bad!r}: expected an int in 0..2 \(the"):
            make_bank_river(bad, **options)


def test_the_cache_drops_its_least_recently_used_files_and_only_its_own(tmp_path, monkeypatch):
    """Over its size bound the cache removes its oldest-used files first, never a file it does
    not name as its own nor the entry just used; a bad bound is one line."""
    names = [f"{i:032x}.{kind}.npz" for i, kind in enumerate(["rules", "worlds", "rules"])]
    for age, name in enumerate(names):  # names[0] the least recently used
        (tmp_path / name).write_bytes(b"x" * 100)
        os.utime(tmp_path / name, (1_000 + age, 1_000 + age))
    foreign = tmp_path / "notes.npz"
    foreign.write_bytes(b"y" * 1_000)
    with pytest.warns(UserWarning, match=r"removed the 1 least recently used file\(s\)"):
        removed = bank.prune_cache(tmp_path, (tmp_path / names[2],), limit=250)
    assert removed == [tmp_path / names[0]]
    assert foreign.exists() and all((tmp_path / n).exists() for n in names[1:])
    # The kept entry stays even when it alone is over the bound.
    with pytest.warns(UserWarning):
        assert bank.prune_cache(tmp_path, (tmp_path / names[2],), limit=50) == [tmp_path / names[1]]
    assert bank.prune_cache(tmp_path, (), limit=None) == []
    monkeypatch.setenv(bank.CACHE_LIMIT_VAR, "0")
    assert bank.cache_limit_bytes() is None
    monkeypatch.setenv(bank.CACHE_LIMIT_VAR, "2.5")
    assert bank.cache_limit_bytes() == 2_500_000_000
    for bad in ("-1", "lots", "nan"):
        monkeypatch.setenv(bank.CACHE_LIMIT_VAR, bad)
        with pytest.raises(ValueError, match=rf"SYNJAX_RIVER_CACHE_GB='{bad}': expected a number"):
            bank.cache_limit_bytes()
