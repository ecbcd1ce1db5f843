"""The BC expert: its loss and accuracy vs NumPy, learning, and the validity mask of bc_train."""

from __future__ import annotations

import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.agents import bc
from synjax.agents.networks import ActionSpec, PolicyNet
from synjax.data import buffer

D, N, CAP = 6, 100, 160


def np_log_softmax(x):
    x = np.asarray(x, np.float64)
    m = x.max(-1, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(-1, keepdims=True))


def synthetic(dims, multi, seed=0):
    """A learnable dataset: each branch's action is the argmax of a fixed linear map of obs."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(N, D)).astype(np.float32)
    acts = [np.argmax(obs @ rng.normal(size=(D, n)), -1) for n in dims]
    act = np.stack(acts, -1) if multi else acts[0]
    return obs, act.astype(np.int32)


train = jax.jit(bc.bc_train, static_argnames=("network", "epochs", "minibatch_size"))
# Jitted for speed: one compile, not one per op.
loss_jit = jax.jit(bc.bc_loss, static_argnums=1)
accuracy_jit = jax.jit(bc.accuracy, static_argnums=1)
river_weights_jit = jax.jit(bc.river_weights)


def run(net, params, ds, rows, valid, epochs, seed=0):
    opt = bc.bc_optimizer(jnp.float32(3e-3)).init(params)
    return train(
        net,
        params,
        opt,
        ds,
        rows=rows,
        row_valid=valid,
        key=jax.random.PRNGKey(seed),
        epochs=epochs,
        minibatch_size=16,
        lr=jnp.float32(3e-3),
        ent_coef=jnp.float32(1e-3),
    )


@pytest.mark.parametrize("dims,multi", [((5,), False), ((2, 3), True)])
def test_bc_loss_and_accuracy_match_numpy(dims, multi):
    obs, act = synthetic(dims, multi)
    net = PolicyNet(ActionSpec(dims, multi), (8,))
    init = jax.jit(lambda k, o: jax.tree.map(lambda x: 5 * x, net.init(k, o)))  # one compile
    params = init(jax.random.PRNGKey(0), obs[:1])
    w = (np.arange(N) % 3 != 0).astype(np.float32)
    loss, m = loss_jit(params, net, obs, act, jnp.asarray(w), jnp.float32(0.1))
    logits = np.asarray(jax.jit(net.apply)(params, obs), np.float64)
    a2 = act if multi else act[:, None]
    lp, ent, hit = 0.0, 0.0, np.ones(N, bool)
    for i, part in enumerate(np.split(logits, np.cumsum(dims)[:-1], -1)):
        ls = np_log_softmax(part)
        lp = lp + ls[np.arange(N), a2[:, i]]
        ent = ent - (np.exp(ls) * ls).sum(-1)
        hit &= part.argmax(-1) == a2[:, i]
    nll = -(lp * w).sum() / w.sum()
    H = (ent * w).sum() / w.sum()
    np.testing.assert_allclose(float(m["bc_nll"]), nll, rtol=1e-5)
    np.testing.assert_allclose(float(m["bc_entropy"]), H, rtol=1e-5)
    np.testing.assert_allclose(float(loss), nll - 0.1 * H, rtol=1e-5)
    acc = accuracy_jit(params, net, obs, act, jnp.asarray(w))
    np.testing.assert_allclose(float(acc), (hit * w).sum() / w.sum(), rtol=1e-6)
    # No valid rows: zero loss, zero accuracy (no NaN from 0 / 0).
    z = jnp.zeros(N)
    assert float(loss_jit(params, net, obs, act, z, jnp.float32(0.1))[0]) == 0.0
    assert float(accuracy_jit(params, net, obs, act, z)) == 0.0


@pytest.fixture(scope="module")
def discrete_setup():
    dims = (5,)
    obs, act = synthetic(dims, False)
    ds = buffer.from_demonstrations(obs, act, CAP)
    net = PolicyNet(ActionSpec(dims, False), (32, 32))
    params = jax.jit(net.init)(jax.random.PRNGKey(1), obs[:1])  # one compile, not one per op
    return net, params, ds


def test_bc_train_learns(discrete_setup):
    net, params, ds = discrete_setup
    rows, valid = jnp.arange(N), jnp.ones(N, bool)
    _, _, m0 = run(net, params, ds, rows, valid, 0)
    p1, _, m1 = run(net, params, ds, rows, valid, 40)
    w = jnp.ones(N)
    l0 = float(loss_jit(params, net, ds.obs[:N], ds.act[:N], w, jnp.float32(0.0))[0])
    l1 = float(loss_jit(p1, net, ds.obs[:N], ds.act[:N], w, jnp.float32(0.0))[0])
    assert l1 < 0.5 * l0, (l0, l1)
    assert float(m1["bc_accuracy"]) > float(m0["bc_accuracy"]) + 0.3
    assert float(m1["bc_accuracy"]) > 0.85
    assert np.isnan(float(m0["bc_nll"]))  # no epochs: no loss terms
    assert np.isfinite(float(m1["bc_nll"])) and np.isfinite(float(m1["bc_entropy"]))


def test_bc_train_multi_discrete_learns():
    dims = (2, 3)
    obs, act = synthetic(dims, True, seed=3)
    ds = buffer.from_demonstrations(obs, act, CAP)
    net = PolicyNet(ActionSpec(dims, True), (32, 32))
    params = jax.jit(net.init)(jax.random.PRNGKey(2), obs[:1])  # one compile, not one per op
    rows, valid = jnp.arange(N), jnp.ones(N, bool)
    _, _, m = run(net, params, ds, rows, valid, 40)
    assert float(m["bc_accuracy"]) > 0.7


def test_no_valid_rows_leaves_params_untouched(discrete_setup):
    net, params, ds = discrete_setup
    opt = bc.bc_optimizer(jnp.float32(3e-3)).init(params)
    p, o, m = run(net, params, ds, jnp.arange(N), jnp.zeros(N, bool), 3)
    for a, b in zip(jax.tree.leaves((params, opt)), jax.tree.leaves((p, o)), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(m["bc_accuracy"]) == 0.0


def test_invalid_rows_do_not_influence_training(discrete_setup):
    net, params, ds = discrete_setup
    rng = np.random.default_rng(5)
    valid = np.asarray(rng.random(N) < 0.6)
    rows = jnp.arange(N)
    p1, o1, m1 = run(net, params, ds, rows, jnp.asarray(valid), 3)
    # Scramble the observations and actions of the invalid rows (and of the unused rows).
    obs = np.asarray(ds.obs).copy()
    act = np.asarray(ds.act).copy()
    bad = np.concatenate([~valid, np.ones(CAP - N, bool)])
    obs[bad] = rng.normal(0, 100, size=(bad.sum(), D))
    act[bad] = rng.integers(0, 5, bad.sum())
    ds2 = ds.replace(obs=jnp.asarray(obs), act=jnp.asarray(act))
    p2, o2, m2 = run(net, params, ds2, rows, jnp.asarray(valid), 3)
    for a, b in zip(jax.tree.leaves((p1, o1, m1)), jax.tree.leaves((p2, o2, m2)), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # ...whereas changing a valid row does.
    obs[np.flatnonzero(valid)[0]] += 1.0
    p3, _, _ = run(net, params, ds.replace(obs=jnp.asarray(obs)), rows, jnp.asarray(valid), 3)
    assert any(
        not np.array_equal(np.asarray(a), np.asarray(b))
        for a, b in zip(jax.tree.leaves(p1), jax.tree.leaves(p3), strict=True)
    )


def test_reported_accuracy_counts_valid_rows_only(discrete_setup):
    net, params, ds = discrete_setup
    valid = jnp.arange(N) < 64
    p1, _, m1 = run(net, params, ds, jnp.arange(N), valid, 2)
    acc = accuracy_jit(p1, net, ds.obs[:64], ds.act[:64], jnp.ones(64))
    np.testing.assert_allclose(float(m1["bc_accuracy"]), float(acc), rtol=1e-6)


def test_river_weights_count_every_river_the_same():
    river = jnp.asarray([0, 0, 0, 0, 1, 1, 2, 5, 5, 5, 7, 0])
    valid = jnp.asarray([1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0], bool)  # river 7: invalid only
    w = np.asarray(river_weights_jit(river, valid))
    assert (w[~np.asarray(valid)] == 0).all()
    per_river = {r: w[np.asarray(valid) & (np.asarray(river) == r)] for r in (0, 1, 2, 5)}
    for r, ws in per_river.items():
        np.testing.assert_allclose(ws, ws[0], err_msg=str(r))  # equal within a river
        np.testing.assert_allclose(ws.sum(), 10 / 4, rtol=1e-6, err_msg=str(r))  # equal totals
    np.testing.assert_allclose(w[np.asarray(valid)].mean(), 1.0, rtol=1e-6)
    assert float(river_weights_jit(river, jnp.zeros(12, bool)).sum()) == 0.0


def test_the_balanced_loss_is_the_mean_over_rivers_of_their_mean_loss(discrete_setup):
    net, params, ds = discrete_setup
    params = jax.tree.map(lambda x: 5 * x, params)  # losses that differ from row to row
    log_prob = jax.jit(lambda p, o, a: net.action_spec.distribution(net.apply(p, o)).log_prob(a))
    lp = np.asarray(log_prob(params, ds.obs[:N], ds.act[:N]))  # one compile, not one per op
    river = np.zeros(N, np.int32)  # rivers of 70, 20 and 10 rows, from the best fitted up
    river[np.argsort(-lp)[70:]] = 1
    river[np.argsort(-lp)[90:]] = 2
    w = river_weights_jit(jnp.asarray(river), jnp.ones(N, bool))
    _, m = loss_jit(params, net, ds.obs[:N], ds.act[:N], w, jnp.float32(0.0), jnp.float32(N))
    per_river = [-lp[river == r].mean() for r in (0, 1, 2)]
    np.testing.assert_allclose(float(m["bc_nll"]), np.mean(per_river), rtol=1e-5)
    assert abs(np.mean(per_river) - (-lp.mean())) > 1e-3  # not the plain mean here


train_static = jax.jit(
    bc.bc_train, static_argnames=("network", "epochs", "minibatch_size", "river_balance")
)


def test_river_balance_off_is_the_unbalanced_training(discrete_setup):
    """Off (a Python bool, the unbalanced program) and traced off (a lane of a program with
    balanced lanes) train bit for bit alike; on reweights where rivers are uneven, and with
    one river present it is the unbalanced training to rounding."""
    net, params, ds = discrete_setup
    opt = bc.bc_optimizer(jnp.float32(3e-3)).init(params)
    rows, valid = jnp.arange(N), jnp.arange(N) < 90

    def fit(data, balance):
        kw = dict(rows=rows, row_valid=valid, key=jax.random.PRNGKey(3), epochs=3)
        kw.update(minibatch_size=16, lr=jnp.float32(3e-3), ent_coef=jnp.float32(1e-3))
        if isinstance(balance, bool):
            return train_static(net, params, opt, data, river_balance=balance, **kw)
        return train(net, params, opt, data, river_balance=balance, **kw)

    uneven = ds.replace(river=jnp.asarray(np.repeat([0, 3, 0], [70, 30, CAP - N]), jnp.int32))
    off = jax.tree.leaves(fit(uneven, False))
    for x, y in zip(off, jax.tree.leaves(fit(uneven, jnp.bool_(False))), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    on = jax.tree.leaves(fit(uneven, True))
    for x, y in zip(on, jax.tree.leaves(fit(uneven, jnp.bool_(True))), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-7)
    assert any(not np.allclose(x, y) for x, y in zip(off, on, strict=True))
    one_river = jax.tree.leaves(fit(ds.replace(river=jnp.full(CAP, 4, jnp.int32)), True))
    for x, y in zip(off, one_river, strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-6)


PAPER_EXPERT = Path(__file__).resolve().parents[3] / "shared/data/paper_bc_expert_cliff.npz"


def _weights(hidden=(32, 32), obs_dim=25, n_logits=5, **override):
    sizes = [obs_dim, *hidden, n_logits]
    names = [f"hidden_{i}" for i in range(len(hidden))] + ["logits"]
    rng = np.random.default_rng(0)
    out = {}
    for i, n in enumerate(names):
        out[f"{n}_kernel"] = rng.normal(size=(sizes[i], sizes[i + 1])).astype(np.float32)
        out[f"{n}_bias"] = rng.normal(size=(sizes[i + 1],)).astype(np.float32)
    out.update(override)
    return {k: v for k, v in out.items() if v is not None}


def test_expert_weights_are_the_x_at_kernel_plus_bias_mlp(tmp_path):
    from synjax.agents.bc import load_expert_weights
    from synjax.agents.networks import ActionSpec, PolicyNet

    w = _weights()
    np.savez(tmp_path / "w.npz", **w)
    params = load_expert_weights(tmp_path / "w.npz", (32, 32), 25, 5)
    x = np.random.default_rng(1).normal(size=(7, 25)).astype(np.float32)
    h = np.tanh(
        np.tanh(x @ w["hidden_0_kernel"] + w["hidden_0_bias"]) @ w["hidden_1_kernel"]
        + w["hidden_1_bias"]
    )
    want = h @ w["logits_kernel"] + w["logits_bias"]
    got = PolicyNet(ActionSpec((5,), False), (32, 32), "mlp").apply(params, jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(
    "override,message",
    [
        (
            {"hidden_0_kernel": np.zeros((24, 32), np.float32)},
            r"'hidden_0_kernel' has shape \(24, 32\), expected \(25, 32\)",
        ),
        ({"logits_bias": None}, r"no array 'logits_bias'"),
        ({"extra": np.zeros(3, np.float32)}, r"unexpected arrays \['extra'\]"),
        ({"hidden_1_bias": np.full(32, np.nan, np.float32)}, r"'hidden_1_bias' must hold finite"),
    ],
)
def test_bad_expert_weights_are_named(tmp_path, override, message):
    from synjax.agents.bc import load_expert_weights

    np.savez(tmp_path / "w.npz", **_weights(**override))
    with pytest.raises(ValueError, match=message):
        load_expert_weights(tmp_path / "w.npz", (32, 32), 25, 5)
    (tmp_path / "text.npz").write_text("not an archive")
    with pytest.raises(ValueError, match=r"text.npz: not an .npz of expert weights"):
        load_expert_weights(tmp_path / "text.npz", (32, 32), 25, 5)


def test_float16_weights_warn_float64_ones_do_not(tmp_path):
    """float16 weights are used exactly as stored, as float32, with a warning that they keep
    about 3 digits; float64 ones are rounded to float32 silently (as any float32 model is)."""
    from synjax.agents.bc import load_expert_weights

    w = _weights()
    np.savez(tmp_path / "half.npz", **{k: v.astype(np.float16) for k, v in w.items()})
    with pytest.warns(
        UserWarning,
        match=r"half\.npz: 'hidden_0_bias' and others hold float16 "
        r"weights \(about 3 significant digits\), used as float32",
    ):
        params = load_expert_weights(tmp_path / "half.npz", (32, 32), 25, 5)
    kernel = params["params"]["policy"]["MLP_0"]["Dense_0"]["kernel"]
    assert kernel.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(kernel), w["hidden_0_kernel"].astype(np.float16))
    np.savez(tmp_path / "double.npz", **{k: v.astype(np.float64) for k, v in w.items()})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_expert_weights(tmp_path / "double.npz", (32, 32), 25, 5)
    np.savez(tmp_path / "big.npz", **{**w, "logits_bias": np.full(5, 1e39)})
    with pytest.raises(ValueError, match=r"'logits_bias' has values beyond float32's range"):
        load_expert_weights(tmp_path / "big.npz", (32, 32), 25, 5)


def test_weights_files_are_checked_from_their_headers(tmp_path):
    """A weights file declaring a huge array is refused from its header, before reading it."""
    import zipfile

    from synjax.agents.bc import load_expert_weights

    path = tmp_path / "forged.npz"
    with zipfile.ZipFile(path, "w") as zf, zf.open("hidden_0_kernel.npy", "w") as f:
        np.lib.format.write_array_header_1_0(
            f, {"descr": "<f4", "fortran_order": False, "shape": (2_500_000_000_000,)}
        )
        f.write(bytes(16))
    with pytest.raises(
        ValueError,
        match=r"forged\.npz: expert weights: 'hidden_0_kernel' declares "
        r"shape \(2500000000000,\) of float32, 9\.1 TiB in memory",
    ):
        load_expert_weights(path, (32, 32), 25, 5)


@pytest.mark.skipif(not PAPER_EXPERT.exists(), reason="shared paper expert absent")
def test_the_papers_expert_flies_as_the_reference_measured():
    """shared/data/README.md: greedy 69% full laps and 16.5% falls under the reference rules
    (2000 episodes); 4000 episodes here, binomial standard error about 0.7%."""
    from synjax.agents.bc import load_expert_weights
    from synjax.agents.evaluation import evaluate
    from synjax.agents.networks import ActionSpec, PolicyNet

    env, params = synjax.make("CliffCircular-v0")
    w = load_expert_weights(PAPER_EXPERT, (32, 32), 25, 5)
    net = PolicyNet(ActionSpec((5,), False), (32, 32), "mlp")
    res = evaluate(
        jax.random.PRNGKey(7),
        lambda o: net.apply(w, o),
        env,
        params,
        n_episodes=4000,
        max_steps=128,
        action_spec=net.action_spec,
        greedy=True,
    )
    ret = np.asarray(res.returns)
    assert 0.65 <= (ret == 20).mean() <= 0.73
    assert 0.13 <= (ret < 0).mean() <= 0.20
