"""The behaviour-cloning expert: maximum likelihood with an entropy bonus, pure and jittable.

`bc_train` runs `epochs` passes over a fixed-size set of dataset rows with a validity mask
(`rows`, `row_valid`), in minibatches of `minibatch_size`; a partly filled last minibatch is
averaged over its valid rows and an empty one changes nothing (as a data loader over the valid
rows would do). So it can run inside `lax.cond` in the training scan.
"""

from __future__ import annotations

import math
import os
import zipfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from synjax.agents.networks import PolicyNet, action_distribution
from synjax.data.buffer import ExpertDataset


def bc_optimizer(lr: jax.Array) -> optax.GradientTransformation:
    return optax.adam(lr)


def bc_loss(
    params: Any,
    network: PolicyNet,
    obs: jax.Array,
    act: jax.Array,
    weight: jax.Array,
    ent_coef: jax.Array,
    multi: bool,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Weighted mean of `-log pi(a|s) - ent_coef * H(pi(.|s))` over the rows with weight 1."""
    dist = action_distribution(network.apply(params, obs), network.action_dims, multi)
    n = jnp.maximum(weight.sum(), 1.0)
    nll = -(dist.log_prob(act) * weight).sum() / n
    ent = (dist.entropy() * weight).sum() / n
    return nll - ent_coef * ent, {"bc_nll": nll, "bc_entropy": ent}


def accuracy(
    params: Any, network: PolicyNet, obs: jax.Array, act: jax.Array, weight: jax.Array, multi: bool
) -> jax.Array:
    """Fraction of weighted rows whose greedy action equals `act` (all branches, if several)."""
    mode = action_distribution(network.apply(params, obs), network.action_dims, multi).mode()
    hit = jnp.all(mode == act, axis=-1) if multi else mode == act
    return (hit * weight).sum() / jnp.maximum(weight.sum(), 1.0)


def bc_train(
    network: PolicyNet,
    params: Any,
    opt_state: Any,
    dataset: ExpertDataset,
    rows: jax.Array,
    row_valid: jax.Array,
    key: jax.Array,
    epochs: int,
    minibatch_size: int,
    lr: jax.Array,
    ent_coef: jax.Array,
    multi: bool,
) -> tuple[Any, Any, dict[str, jax.Array]]:
    """Train on `dataset[rows]` (where `row_valid`) for `epochs` epochs.

    Returns `(params, opt_state, metrics)`; metrics: mean loss terms of the last epoch and the
    action accuracy on the training rows after training.
    """
    tx = bc_optimizer(lr)
    n_rows = rows.shape[0]
    n_mb = math.ceil(n_rows / minibatch_size)
    pad = n_mb * minibatch_size - n_rows

    def minibatch(state, idx_w):
        params, opt_state = state
        idx, w = idx_w
        grads, m = jax.grad(bc_loss, has_aux=True)(
            params, network, dataset.obs[idx], dataset.act[idx], w, ent_coef, multi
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
        w = jnp.concatenate([row_valid[perm], jnp.zeros((pad,), bool)]).astype(jnp.float32)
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
    metrics["bc_accuracy"] = accuracy(
        params, network, dataset.obs[rows], dataset.act[rows], w, multi
    )
    return params, opt_state, metrics


def load_expert_weights(
    path: str | os.PathLike, hidden: tuple[int, ...], obs_dim: int, n_logits: int
) -> dict[str, Any]:
    """An MLP expert's weights from an `.npz` as `PolicyNet(hidden)` parameters.

    The file holds `hidden_{i}_kernel` (in, out) and `hidden_{i}_bias` (out,) for each hidden
    layer (tanh) and `logits_kernel`, `logits_bias`, in the `x @ kernel + bias` convention (the
    format of the paper's shipped CliffCircular expert, `shared/data/paper_bc_expert_cliff.npz`).
    Every array is checked against the network (`hidden`), the env's observation size
    `obs_dim` and its `n_logits` action logits: a ValueError names the file, the array and the
    shape expected.
    """
    path = Path(path)
    if not (path.is_file() and zipfile.is_zipfile(path)):
        raise ValueError(f"{path}: not an .npz of expert weights (no such file, or not a zip of "
                         ".npy arrays as np.savez writes)")  # fmt: skip
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: np.asarray(f[k]) for k in f.files}
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a readable .npz of expert weights ({e})") from None
    sizes = [obs_dim, *hidden, n_logits]
    names = [f"hidden_{i}" for i in range(len(hidden))] + ["logits"]
    expected = {}
    for i, name in enumerate(names):
        expected[f"{name}_kernel"] = (sizes[i], sizes[i + 1])
        expected[f"{name}_bias"] = (sizes[i + 1],)
    unknown = sorted(set(arrays) - set(expected))
    if unknown:
        raise ValueError(f"{path}: unexpected arrays {unknown}; expected {sorted(expected)} "
                         f"for a {list(hidden)} MLP")  # fmt: skip
    for key, shape in expected.items():
        if key not in arrays:
            raise ValueError(f"{path}: no array {key!r} (a {list(hidden)} MLP needs {sorted(expected)})")
        a = arrays[key]
        if a.shape != shape:
            raise ValueError(
                f"{path}: {key!r} has shape {a.shape}, expected {shape} (observation size "
                f"{obs_dim}, hidden {list(hidden)}, {n_logits} action logits)"
            )  # fmt: skip
        if not np.issubdtype(a.dtype, np.floating) or not np.isfinite(a).all():
            raise ValueError(f"{path}: {key!r} must hold finite floating-point numbers")
    layers = {
        f"Dense_{i}": {"kernel": jnp.asarray(arrays[f"{n}_kernel"], jnp.float32),
                       "bias": jnp.asarray(arrays[f"{n}_bias"], jnp.float32)}
        for i, n in enumerate(names)
    }  # fmt: skip
    return {"params": {"policy": {"MLP_0": layers}}}
