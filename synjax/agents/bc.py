"""The behaviour-cloning expert: maximum likelihood with an entropy bonus, pure and jittable.

The synergy trains its expert with `bc_train` (fixed-size masked rows, so it runs inside the
training scan); `fit_expert` / `expert_report` fit and evaluate one with the same settings for
reports and experiments (`python -m synjax.agents.bc_cli`).
"""

from __future__ import annotations

import math
import os
import warnings
import zipfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from synjax.agents.config import AlgorithmConfig
from synjax.agents.evaluation import evaluate
from synjax.agents.networks import ActionSpec, PolicyNet, apply_rows
from synjax.data.buffer import ExpertDataset, from_demonstrations
from synjax.data.demos import Demonstrations, read_npz


def bc_optimizer(lr: jax.Array) -> optax.GradientTransformation:
    return optax.adam(lr)


def bc_loss(
    params: Any,
    network: PolicyNet,
    obs: jax.Array,
    act: jax.Array,
    weight: jax.Array,
    ent_coef: jax.Array,
    n_rows: jax.Array | None = None,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """`-log pi(a|s) - ent_coef * H(pi(.|s))` summed with `weight` over `n_rows` (None: the
    weights' sum, so 0/1 weights give the mean over the rows of weight 1; `act`:
    `network.action_spec.shape(B)`)."""
    dist = network.action_spec.distribution(network.apply(params, obs))
    n = jnp.maximum(weight.sum() if n_rows is None else n_rows, 1.0)
    nll = -(dist.log_prob(act) * weight).sum() / n
    ent = (dist.entropy() * weight).sum() / n
    return nll - ent_coef * ent, {"bc_nll": nll, "bc_entropy": ent}


def accuracy(
    params: Any, network: PolicyNet, obs: jax.Array, act: jax.Array, weight: jax.Array
) -> jax.Array:
    """Fraction of weighted rows whose greedy action equals `act` (all branches, if several)."""
    spec = network.action_spec
    hit = spec.matches(spec.distribution(apply_rows(network, params, obs)).mode(), act)
    return (hit * weight).sum() / jnp.maximum(weight.sum(), 1.0)


def river_weights(river: jax.Array, valid: jax.Array) -> jax.Array:
    """`(k,)` float32 weights of the rows `river` `(k,)` int32 where `valid` `(k,)`: each the
    inverse of its river's number of valid rows, scaled so that the valid rows' mean weight
    is 1 (every river present weighs the same in all); 0 where not valid."""
    big = jnp.iinfo(jnp.int32).max  # invalid rows sort last and match no valid river
    keyed = jnp.where(valid, river, big)
    ordered = jnp.sort(keyed)
    count = jnp.searchsorted(ordered, keyed, side="right") - jnp.searchsorted(
        ordered, keyed, side="left"
    )
    inverse = jnp.where(valid, 1.0 / jnp.maximum(count, 1).astype(jnp.float32), 0.0)
    n_rivers = inverse.sum()  # each river's rows add up to 1
    n_valid = valid.sum().astype(jnp.float32)
    return inverse * jnp.where(n_rivers > 0, n_valid / n_rivers, 0.0)


def bc_train(
    network: PolicyNet,
    params: Any,
    opt_state: Any,
    dataset: ExpertDataset,
    *,
    rows: jax.Array,
    row_valid: jax.Array,
    key: jax.Array,
    epochs: int,
    minibatch_size: int,
    lr: jax.Array,
    ent_coef: jax.Array,
    river_balance: bool | jax.Array = False,
) -> tuple[Any, Any, dict[str, jax.Array]]:
    """Train on `dataset[rows]` (where `row_valid`) for `epochs` epochs; a partly filled
    minibatch averages its valid rows, an empty one changes nothing. With `river_balance`
    (a Python bool, or traced) each row weighs `river_weights` of the rows' rivers, so that
    every river among them counts the same; a minibatch's loss is then its weighted sum over
    its valid rows.

    Returns `(params, opt_state, metrics)`: the last epoch's loss terms, then the accuracy
    (unweighted).
    """
    tx = bc_optimizer(lr)
    n_rows = rows.shape[0]
    n_mb = math.ceil(n_rows / minibatch_size)
    pad = n_mb * minibatch_size - n_rows
    balanced = river_balance is not False
    weights = row_valid.astype(jnp.float32)
    if balanced:
        weights = jnp.where(river_balance, river_weights(dataset.river[rows], row_valid), weights)

    def minibatch(state, idx_w):
        params, opt_state = state
        idx, w = idx_w
        # The balanced loss's row count: its valid rows, the rows of positive weight.
        n = (w > 0).sum().astype(jnp.float32) if balanced else None
        grads, m = jax.grad(bc_loss, has_aux=True)(
            params, network, dataset.obs[idx], dataset.act[idx], w, ent_coef, n
        )
        updates, new_opt = tx.update(grads, opt_state, params)
        new_params = optax.apply_updates(params, updates)
        any_rows = w.sum() > 0  # an empty minibatch leaves params and Adam state untouched
        params, opt_state = jax.tree.map(
            lambda a, b: jnp.where(any_rows, a, b), (new_params, new_opt), (params, opt_state)
        )
        return (params, opt_state), m

    def epoch(state, k):
        # Valid rows first, in random order; invalid ones sort to the end and weigh 0.
        perm = jnp.argsort(jnp.where(row_valid, jax.random.uniform(k, (n_rows,)), 2.0))
        idx = jnp.concatenate([rows[perm], jnp.zeros((pad,), rows.dtype)])
        w = jnp.concatenate([weights[perm], jnp.zeros((pad,), jnp.float32)])
        shape = (n_mb, minibatch_size)
        return jax.lax.scan(minibatch, state, (idx.reshape(shape), w.reshape(shape)))

    if epochs > 0:
        (params, opt_state), m = jax.lax.scan(
            epoch, (params, opt_state), jax.random.split(key, epochs)
        )
        metrics = jax.tree.map(lambda x: x[-1].mean(), m)
    else:
        metrics = {"bc_nll": jnp.float32(jnp.nan), "bc_entropy": jnp.float32(jnp.nan)}
    w = row_valid.astype(jnp.float32)
    metrics["bc_accuracy"] = accuracy(params, network, dataset.obs[rows], dataset.act[rows], w)
    return params, opt_state, metrics


def load_expert_weights(
    path: str | os.PathLike, hidden: tuple[int, ...], obs_dim: int, n_logits: int
) -> dict[str, Any]:
    """An MLP expert's weights from an `.npz` (the paper's format, docs/cliff_circular.md) as
    `PolicyNet(hidden)` parameters, float32; ValueError naming a mismatched array."""
    path = Path(path)
    if not (path.is_file() and zipfile.is_zipfile(path)):
        raise ValueError(
            f"{path}: not an .npz of expert weights (no such file, or not a zip of "
            ".npy arrays as np.savez writes)"
        )
    arrays = read_npz(path, f"{path}: expert weights", error=ValueError)
    sizes = [obs_dim, *hidden, n_logits]
    names = [f"hidden_{i}" for i in range(len(hidden))] + ["logits"]
    expected = {}
    for i, name in enumerate(names):
        expected[f"{name}_kernel"] = (sizes[i], sizes[i + 1])
        expected[f"{name}_bias"] = (sizes[i + 1],)
    unknown = sorted(set(arrays) - set(expected))
    if unknown:
        raise ValueError(
            f"{path}: unexpected arrays {unknown}; expected {sorted(expected)} "
            f"for a {list(hidden)} MLP"
        )
    for key, shape in expected.items():
        if key not in arrays:
            raise ValueError(
                f"{path}: no array {key!r} (a {list(hidden)} MLP needs {sorted(expected)})"
            )
        a = arrays[key]
        if a.shape != shape:
            raise ValueError(
                f"{path}: {key!r} has shape {a.shape}, expected {shape} (observation size "
                f"{obs_dim}, hidden {list(hidden)}, {n_logits} action logits)"
            )
        if not np.issubdtype(a.dtype, np.floating) or not np.isfinite(a).all():
            raise ValueError(f"{path}: {key!r} must hold finite floating-point numbers")
        if np.abs(a).max(initial=0) > np.finfo(np.float32).max:
            raise ValueError(f"{path}: {key!r} has values beyond float32's range (the expert's)")
    half = sorted(k for k, a in arrays.items() if a.dtype.itemsize < 4)
    if half:
        warnings.warn(
            f"{path}: {half[0]!r}{' and others' if len(half) > 1 else ''} hold "
            f"{arrays[half[0]].dtype} weights (about 3 significant digits), used as float32: if "
            "they were rounded from a float32 expert, its logits differ from that expert's by "
            "about 1e-3 and near-tied greedy actions may too; save float32 weights to use the "
            "expert exactly",
            stacklevel=2,
        )
    layers = {
        f"Dense_{i}": {
            "kernel": jnp.asarray(arrays[f"{n}_kernel"], jnp.float32),
            "bias": jnp.asarray(arrays[f"{n}_bias"], jnp.float32),
        }
        for i, n in enumerate(names)
    }
    return {"params": {"policy": {"MLP_0": layers}}}


def demo_act(act: np.ndarray, spec: ActionSpec) -> np.ndarray:
    """Demonstrated actions `(T,)` or `(T, k)` as int32 `spec.shape(T)` ((T, 1) and (T,) serve
    either one-branch kind); ValueError for another number of branches."""
    act = np.asarray(act, np.int32)
    want = spec.shape(len(act))
    if act.size != math.prod(want):
        raise ValueError(
            f"demonstrated actions have shape {act.shape}, expected {want} "
            f"({len(spec.dims)} branch(es) of {spec.dims} choices)"
        )
    return act.reshape(want)


def demo_obs(demos: Demonstrations, env: Any, env_params: Any) -> np.ndarray:
    """The demonstrations' rows in the env's observation shape (pixels left 0..255)."""
    obs_shape = tuple(env.observation_space(env_params).shape)
    return np.asarray(demos.obs, np.float32).reshape((demos.n_steps,) + obs_shape)


def fit_expert(
    demos: Demonstrations,
    env: Any,
    env_params: Any,
    key: jax.Array,
    *,
    config: AlgorithmConfig | None = None,
    hidden: tuple[int, ...] | None = None,
    epochs: int | None = None,
    train_rows: np.ndarray | None = None,
) -> tuple[PolicyNet, Any, dict[str, float]]:
    """A BC expert fitted to `demos` (or its `train_rows`) as the trainer fits its initial one,
    by `config`'s bc_* fields (`hidden`, `epochs` override them).

    Returns `(net, params, metrics)`: `bc_accuracy`, `bc_nll` on the training rows.
    """
    c = AlgorithmConfig() if config is None else config
    hidden = tuple(c.bc_hidden if hidden is None else hidden)
    epochs = c.bc_init_epochs if epochs is None else epochs
    obs = demo_obs(demos, env, env_params)
    spec = ActionSpec.of(env.action_space(env_params))
    net = PolicyNet(spec, hidden, "cnn" if obs.ndim == 4 else "mlp")
    k_init, k_train, _ = jax.random.split(key, 3)  # the third: the caller's evaluation key
    params = net.init(k_init, jnp.asarray(obs[:1]))
    lr, ent = jnp.float32(c.bc_lr), jnp.float32(c.bc_ent_coef)
    opt_state = bc_optimizer(lr).init(params)
    data = from_demonstrations(obs, demo_act(demos.act, spec), demos.n_steps + 1)
    rows = jnp.arange(demos.n_steps) if train_rows is None else jnp.asarray(train_rows)
    train = jax.jit(
        lambda p, o, d, k: bc_train(
            net,
            p,
            o,
            d,
            rows=rows,
            row_valid=jnp.ones_like(rows, bool),
            key=k,
            epochs=epochs,
            minibatch_size=c.bc_minibatch_size,
            lr=lr,
            ent_coef=ent,
        )
    )
    params, _, m = train(params, opt_state, data, k_train)  # data as an argument, not a constant
    return net, params, {"bc_accuracy": float(m["bc_accuracy"]), "bc_nll": float(m["bc_nll"])}


def action_match(net: PolicyNet, params: Any, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
    """`(rows, n_branches)` bool: the expert's greedy action equals the demonstrated one, per
    branch (one column for a single-branch action)."""
    mode = net.action_spec.distribution(net.apply(params, jnp.asarray(obs))).mode()
    return (np.asarray(mode) == np.asarray(act)).reshape(len(obs), -1)


def evaluate_expert(
    net: PolicyNet,
    params: Any,
    env: Any,
    env_params: Any,
    key: jax.Array,
    *,
    n_eval: int,
    eval_steps: int,
    full_return: float,
) -> dict[str, float]:
    """`n_eval` fresh episodes of up to `eval_steps` steps with greedy and with sampled actions:
    `eval_{greedy,sampled}_{mean,std,max,length,laps}` (laps: return >= `full_return`)."""
    out = {}
    for greedy in (True, False):
        res = jax.jit(
            lambda k, g=greedy: evaluate(
                k,
                lambda o: net.apply(params, o),
                env,
                env_params,
                n_episodes=n_eval,
                max_steps=eval_steps,
                action_spec=net.action_spec,
                greedy=g,
            )
        )(key)
        name = "greedy" if greedy else "sampled"
        ret = np.asarray(res.returns)
        out[f"eval_{name}_mean"] = float(ret.mean())
        out[f"eval_{name}_std"] = float(ret.std())
        out[f"eval_{name}_max"] = float(ret.max())
        out[f"eval_{name}_length"] = float(np.asarray(res.lengths).mean())
        out[f"eval_{name}_laps"] = int((ret >= full_return - 1e-4).sum())
    return out


def expert_report(
    demos: Demonstrations,
    env: Any,
    env_params: Any,
    *,
    seed: int,
    n_eval: int,
    eval_steps: int,
    full_return: float,
    config: AlgorithmConfig | None = None,
) -> dict[str, Any]:
    """The BC expert on `demos` (`fit_expert`'s settings): accuracy overall and per branch, and
    its evaluation (`evaluate_expert`)."""
    key = jax.random.PRNGKey(seed)
    net, params, out = fit_expert(demos, env, env_params, key, config=config)
    act = demo_act(demos.act, net.action_spec)
    match = action_match(net, params, demo_obs(demos, env, env_params), act)
    out["branch_accuracy"] = [float(x) for x in match.mean(axis=0)]
    out.update(
        evaluate_expert(
            net,
            params,
            env,
            env_params,
            jax.random.split(key, 3)[2],
            n_eval=n_eval,
            eval_steps=eval_steps,
            full_return=full_return,
        )
    )
    return out
