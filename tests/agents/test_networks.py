"""Action distributions, cross-entropy and the networks against plain NumPy computations."""

from __future__ import annotations

import distrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.agents.networks import ActionSpec, ActorCritic, MultiCategorical, PolicyNet


def np_log_softmax(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64)
    m = x.max(axis=-1, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(axis=-1, keepdims=True))


def np_branches(x: np.ndarray, dims) -> list[np.ndarray]:
    return np.split(np.asarray(x), np.cumsum(dims)[:-1], axis=-1)


def random_logits(seed: int, batch: tuple[int, ...], dims) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 2.0, batch + (sum(dims),)).astype(np.float32)


MULTI_DIMS = [(3, 3, 3, 3), (2, 5), (4,), (1, 3)]


@pytest.mark.parametrize("dims", MULTI_DIMS)
def test_multicategorical_log_prob_entropy_mode(dims):
    batch = (7, 3)
    logits = random_logits(1, batch, dims)
    rng = np.random.default_rng(2)
    actions = np.stack([rng.integers(0, n, batch) for n in dims], axis=-1).astype(np.int32)
    dist = ActionSpec(dims, multi=True).distribution(jnp.asarray(logits))
    assert isinstance(dist, MultiCategorical)
    assert dist.event_shape == (len(dims),)
    assert dist.batch_shape == batch

    lp = np.zeros(batch)
    ent = np.zeros(batch)
    mode = []
    for i, part in enumerate(np_branches(logits, dims)):
        ls = np_log_softmax(part)
        lp += np.take_along_axis(ls, actions[..., i : i + 1], axis=-1)[..., 0]
        ent += -(np.exp(ls) * ls).sum(-1)
        mode.append(part.argmax(-1))
    np.testing.assert_allclose(
        np.asarray(dist.log_prob(jnp.asarray(actions))), lp, rtol=1e-5, atol=1e-5
    )
    np.testing.assert_allclose(np.asarray(dist.entropy()), ent, rtol=1e-5, atol=1e-5)
    got_mode = np.asarray(dist.mode())
    assert got_mode.dtype == np.int32 and got_mode.shape == batch + (len(dims),)
    np.testing.assert_array_equal(got_mode, np.stack(mode, axis=-1))


@pytest.mark.parametrize("dims", [(3, 3, 3, 3), (2, 5)])
def test_multicategorical_sample_shapes_and_frequencies(dims):
    batch = (5,)
    logits = random_logits(3, batch, dims)
    dist = ActionSpec(dims, multi=True).distribution(jnp.asarray(logits))
    a = np.asarray(dist.sample(seed=jax.random.PRNGKey(0)))
    assert a.shape == batch + (len(dims),) and a.dtype == np.int32
    sample = jax.jit(
        lambda lg, k: ActionSpec(dims, True).distribution(lg).sample(seed=k, sample_shape=(4000,))
    )
    many = np.asarray(sample(jnp.asarray(logits), jax.random.PRNGKey(1)))
    assert many.shape == (4000,) + batch + (len(dims),)
    for i, (n, part) in enumerate(zip(dims, np_branches(logits, dims), strict=True)):
        assert many[..., i].min() >= 0 and many[..., i].max() < n
        freq = np.stack([(many[..., i] == j).mean(0) for j in range(n)], axis=-1)
        np.testing.assert_allclose(freq, np.exp(np_log_softmax(part)), atol=0.05)
    # Log-probs of samples have the batch shape (summed over branches).
    assert np.asarray(dist.log_prob(jnp.asarray(many))).shape == (4000,) + batch


def test_branches_sample_independently():
    # Identical branches must not be given the same key (otherwise samples would coincide).
    dims = (6, 6)
    dist = ActionSpec(dims, multi=True).distribution(jnp.zeros((2000, 12)))
    a = np.asarray(dist.sample(seed=jax.random.PRNGKey(4)))
    assert (a[:, 0] != a[:, 1]).mean() > 0.7


def test_discrete_distribution_matches_numpy():
    dims = (5,)
    logits = random_logits(5, (11,), dims)
    acts = np.random.default_rng(6).integers(0, 5, 11).astype(np.int32)
    dist = ActionSpec(dims, multi=False).distribution(jnp.asarray(logits))
    assert isinstance(dist, distrax.Categorical)
    ls = np_log_softmax(logits)
    np.testing.assert_allclose(
        np.asarray(dist.log_prob(jnp.asarray(acts))), ls[np.arange(11), acts], rtol=1e-5, atol=1e-5
    )
    np.testing.assert_allclose(
        np.asarray(dist.entropy()), -(np.exp(ls) * ls).sum(-1), rtol=1e-5, atol=1e-5
    )
    np.testing.assert_array_equal(np.asarray(dist.mode()), logits.argmax(-1))
    assert np.asarray(dist.sample(seed=jax.random.PRNGKey(0))).shape == (11,)


def np_cross_entropy(target, logits, dims):
    total = 0.0
    for t, lg in zip(np_branches(target, dims), np_branches(logits, dims), strict=True):
        total = total - (np.exp(np_log_softmax(t)) * np_log_softmax(lg)).sum(-1)
    return total


@pytest.mark.parametrize("dims", [(5,), (2,), (3, 3, 3, 3), (2, 5)])
def test_cross_entropy_matches_numpy(dims):
    target = random_logits(7, (9,), dims)
    logits = random_logits(8, (9,), dims)
    spec = ActionSpec(dims, multi=len(dims) > 1)
    got = np.asarray(spec.cross_entropy(jnp.asarray(target), jnp.asarray(logits)))
    assert got.shape == (9,)
    np.testing.assert_allclose(got, np_cross_entropy(target, logits, dims), rtol=1e-5, atol=1e-5)
    # H(p, p) is the entropy of p.
    ent = spec.distribution(jnp.asarray(logits)).entropy()
    np.testing.assert_allclose(
        np.asarray(spec.cross_entropy(jnp.asarray(logits), jnp.asarray(logits))),
        np.asarray(ent),
        rtol=1e-5,
        atol=1e-5,
    )


@pytest.mark.parametrize("dims,multi", [((5,), False), ((3, 3, 3, 3), True), ((2, 5), True)])
def test_one_hot_logits_give_negative_log_prob(dims, multi):
    spec = ActionSpec(dims, multi)
    batch = (6,)
    rng = np.random.default_rng(9)
    if multi:
        acts = np.stack([rng.integers(0, n, batch) for n in dims], axis=-1).astype(np.int32)
    else:
        acts = rng.integers(0, dims[0], batch).astype(np.int32)
    oh = spec.one_hot(jnp.asarray(acts))
    assert oh.shape == batch + (sum(dims),)
    # Its softmax is one-hot on the action.
    for i, part in enumerate(np_branches(np.asarray(oh), dims)):
        a = acts[..., i] if multi else acts
        np.testing.assert_array_equal(np.exp(np_log_softmax(part)), np.eye(part.shape[-1])[a])
    logits = random_logits(10, batch, dims)
    ce = np.asarray(spec.cross_entropy(oh, jnp.asarray(logits)))
    lp = np.asarray(spec.distribution(jnp.asarray(logits)).log_prob(jnp.asarray(acts)))
    np.testing.assert_allclose(ce, -lp, rtol=1e-5, atol=1e-5)


def test_action_spec_of_spaces():
    env, params = synjax.make("CliffCircular-v0")
    assert ActionSpec.of(env.action_space(params)) == ActionSpec((5,), False)
    env, params = synjax.make("CartPole-v1")
    assert ActionSpec.of(env.action_space(params)) == ActionSpec((2,), False)
    from synjax.envs.spaces import MultiDiscrete

    assert ActionSpec.of(MultiDiscrete([3, 3, 3, 3])) == ActionSpec((3, 3, 3, 3), True)
    # One branch of a MultiDiscrete keeps its branch axis.
    assert ActionSpec.of(MultiDiscrete([4])) == ActionSpec((4,), True)
    with pytest.raises(ValueError, match="unsupported action space"):
        ActionSpec.of(object())


def test_action_spec_shapes_and_equality():
    one, multi = ActionSpec((5,), False), ActionSpec([3, np.int64(2)], True)
    assert multi.dims == (3, 2) and all(type(n) is int for n in multi.dims)
    assert hash(multi) == hash(ActionSpec((3, 2), True))  # a static (jit) value
    assert (one.n_logits, multi.n_logits) == (5, 5)
    assert one.shape(4, 7) == (4, 7) and multi.shape(4, 7) == (4, 7, 2) and one.shape() == ()
    a = jnp.array([[0, 1], [2, 1]])
    np.testing.assert_array_equal(multi.matches(a, jnp.array([[0, 1], [2, 0]])), [True, False])
    np.testing.assert_array_equal(one.matches(jnp.array([1, 3]), jnp.array([1, 2])), [True, False])


def test_network_output_shapes_and_init():
    dims = (2, 5)
    obs = jnp.zeros((4, 3, 25))
    ac = ActorCritic(ActionSpec(dims, True), (16, 16))
    params = jax.jit(ac.init)(jax.random.PRNGKey(0), obs)
    assert set(params["params"]) == {"policy", "value"}  # separate networks
    logits, value = jax.eval_shape(ac.apply, params, obs)
    assert logits.shape == (4, 3, sum(dims)) and value.shape == (4, 3)
    pn = PolicyNet(ActionSpec(dims, True), (8,))
    pp = jax.eval_shape(pn.init, jax.random.PRNGKey(1), obs)
    assert jax.eval_shape(pn.apply, pp, obs).shape == (4, 3, sum(dims))
    # Small policy-head init (gain 0.01): near-uniform initial policy.
    x = jax.random.normal(jax.random.PRNGKey(2), (64, 25))
    lg, _ = jax.jit(ac.apply)(params, x)
    assert float(jnp.abs(lg).max()) < 0.2


def test_cnn_torso_shapes():
    obs = jnp.zeros((2, 8, 8, 3), jnp.uint8)
    ac = ActorCritic(ActionSpec((3, 3), True), (4,), torso="cnn")
    params = jax.eval_shape(ac.init, jax.random.PRNGKey(0), obs)
    logits, value = jax.eval_shape(ac.apply, params, obs)
    assert logits.shape == (2, 6) and value.shape == (2,)


def test_cnn_torso_scales_uint8_and_float_pixels_alike():
    """Env images (uint8) and the expert dataset's float32 copies of them give the same output."""
    net = PolicyNet(ActionSpec((3, 3), True), (4,), torso="cnn")
    img = jax.random.randint(jax.random.PRNGKey(0), (2, 16, 16, 3), 0, 256).astype(jnp.uint8)
    params = jax.jit(net.init)(jax.random.PRNGKey(1), img)  # one compile, not one per op
    apply = jax.jit(net.apply)
    np.testing.assert_allclose(
        apply(params, img), apply(params, img.astype(jnp.float32)), rtol=1e-6
    )


def test_cnn_expert_head_keeps_its_gradient_when_its_units_are_driven_alike():
    """Adam's first steps move every input weight of a head unit alike over the torso's
    nonnegative features, shifting the unit on every frame alike (docs/river.md, "collapse").
    The CNN expert's layer-normalised head still passes gradient to the torso then; a plain
    tanh head (the agent's, and the expert's before) saturates on every frame and passes none.
    The vector expert (the shipped weights' MLP) and the agent keep the plain head."""
    spec = ActionSpec((3, 3, 3, 3), True)
    img = jax.random.randint(jax.random.PRNGKey(0), (64, 16, 16, 3), 0, 256).astype(jnp.uint8)
    act = jax.random.randint(jax.random.PRNGKey(1), (64, 4), 0, 3)
    unit_sign = jnp.where(jnp.arange(32) % 2 == 0, 1.0, -1.0)

    def torso_gradients(net, logits_of):
        """The torso's gradient norm with the head undriven and driven (one compile)."""

        def norm(drive):
            params = net.init(jax.random.PRNGKey(2), img)
            head = params["params"]["policy"]["MLP_0"]["Dense_0"]
            head["kernel"] = head["kernel"] + drive * unit_sign  # (256, 32): units' weights alike

            def nll(p):
                return -spec.distribution(logits_of(p)).log_prob(act).mean()

            grads = jax.grad(nll)(params)["params"]["policy"]["CNNTorso_0"]
            return jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree.leaves(grads)))

        return np.asarray(jax.jit(jax.vmap(norm))(jnp.array([0.0, 0.5])))

    expert, agent = PolicyNet(spec, (32, 32), "cnn"), ActorCritic(spec, (32, 32), "cnn")
    free, driven = torso_gradients(expert, lambda p: expert.apply(p, img))
    assert driven > 1e-3 * free, (free, driven)  # attenuated as 1 / drive, not lost
    free, driven = torso_gradients(agent, lambda p: agent.apply(p, img)[0])
    assert driven < 1e-6 * free, (free, driven)
    params = jax.eval_shape(expert.init, jax.random.PRNGKey(0), img)["params"]["policy"]
    assert set(params["MLP_0"]) == {"Dense_0", "LayerNorm_0", "Dense_1", "LayerNorm_1", "Dense_2"}
    vector = PolicyNet(spec, (32, 32)).init(jax.random.PRNGKey(0), jnp.zeros((1, 5)))
    for tree in (vector, jax.eval_shape(agent.init, jax.random.PRNGKey(0), img)):
        assert "LayerNorm_0" not in tree["params"]["policy"]["MLP_0"]


@pytest.mark.parametrize(
    "shape,features,k,s",
    [
        ((64, 64, 3), 16, 3, 2),
        ((15, 17, 4), 5, 3, 2),
        ((8, 8, 3), 4, 3, 1),
        ((9, 9, 2), 3, 5, 3),
    ],
)
def test_patch_conv_equals_flax_conv(shape, features, k, s):
    """Same parameters, initialisation and output as `nn.Conv` ('SAME' padding)."""
    import flax.linen as nn

    from synjax.agents.networks import PatchConv

    x = jax.random.normal(jax.random.key(0), (2, *shape))
    init = nn.initializers.orthogonal(1.4)
    ref = nn.Conv(features, (k, k), strides=(s, s), kernel_init=init)
    ours = PatchConv(features, k, s, kernel_init=init)
    p_ref, p_ours = ref.init(jax.random.key(1), x), ours.init(jax.random.key(1), x)
    assert jax.tree.structure(p_ref) == jax.tree.structure(p_ours)
    for a, b in zip(jax.tree.leaves(p_ref), jax.tree.leaves(p_ours), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    p_ref = jax.tree.map(lambda a: a + 0.1, p_ref)  # a nonzero bias too
    np.testing.assert_allclose(ours.apply(p_ref, x), ref.apply(p_ref, x), rtol=1e-5, atol=1e-5)


# 300 rows: whole chunks and a padded one; 50: one padded chunk; 256 (whole chunks only) is
# the padded case without its padding: slow.
@pytest.mark.parametrize("n", [300, pytest.param(256, marks=pytest.mark.slow), 50])
def test_apply_rows_gives_each_row_what_the_whole_batch_gives(n):
    """A CNN applied in chunks of `CNN_CHUNK_ROWS` (the last one padded) gives every row what
    one pass over the whole batch gives, to float rounding (the convolutions' matmuls see
    other row counts), under vmap over lanes too; an MLP's batch is one pass, bit for bit. The
    CNN actor-critic (outputs a tuple) at every size; the CNN policy and the MLPs (one pass
    whatever the size) at 300 only, since every check compiles two programs."""
    from synjax.agents.networks import CNN_CHUNK_ROWS, apply_rows

    spec = ActionSpec(dims=(3, 3), multi=True)
    obs = jax.random.randint(jax.random.key(0), (2, n, 24, 24, 3), 0, 256).astype(jnp.uint8)
    flat = obs.reshape(2, n, -1).astype(jnp.float32) / 255
    cases = [(ActorCritic(spec, (16,), "cnn"), obs)]  # a tuple of outputs: value and logits
    if n == 300:
        cases += [(PolicyNet(spec, (16,), "cnn"), obs)]
        cases += [(net(spec, (16,), "mlp"), flat) for net in (PolicyNet, ActorCritic)]
    for net, x in cases:
        params = jax.jit(jax.vmap(lambda k, net=net, x=x: net.init(k, x[0, :1])))(
            jax.random.split(jax.random.key(1), 2)
        )  # jitted: one compile, not one per op
        whole = jax.jit(jax.vmap(net.apply))(params, x)
        rows = jax.jit(jax.vmap(lambda p, o, net=net: apply_rows(net, p, o)))(params, x)
        for a, b in zip(jax.tree.leaves(rows), jax.tree.leaves(whole), strict=True):
            assert a.shape == b.shape
            if net.torso == "mlp":
                np.testing.assert_array_equal(a, b)
            else:
                np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    assert 256 > CNN_CHUNK_ROWS  # the cases above span whole, padded and single chunks
