"""Observation history for recorded episodes: each row as `synjax.envs.history.HistoryWrapper`
shows it (the same layout; NumPy only, so loading demonstrations starts no JAX backend)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def stack_history(
    obs: np.ndarray,
    act: np.ndarray,
    episode: np.ndarray,
    *,
    obs_k: int,
    action_k: int,
    action_dims: Sequence[int],
    plane_on: float = 1.0,
) -> np.ndarray:
    """Row t of recorded episodes as `HistoryWrapper` shows it: `obs` (T, D) or (T, H, W, C),
    `act` (T,) or (T, n_branches), `episode` (T,) contiguous; `obs_k`, `action_k`, `action_dims`
    as the wrapper's, `plane_on` a one-hot entry's value (255 for uint8 images). Returns
    (T, k * D + m * A) or (T, H, W, k * C + m * A) in obs's dtype."""
    obs, act, episode = np.asarray(obs), np.asarray(act), np.asarray(episode)
    n = len(obs)
    start = np.concatenate([[True], episode[1:] != episode[:-1]])
    first = np.maximum.accumulate(np.where(start, np.arange(n), 0))  # each row's episode start
    rows = np.arange(n)
    frames = [obs[np.maximum(rows - lag, first)] for lag in range(obs_k - 1, -1, -1)]
    branches = act.reshape(n, len(action_dims))
    hot = np.concatenate([np.eye(d)[branches[:, i]] for i, d in enumerate(action_dims)], axis=1)
    acts = []
    for lag in range(action_k, 0, -1):
        src = rows - lag
        acts.append(np.where((src >= first)[:, None], hot[np.maximum(src, 0)], 0.0) * plane_on)
    if obs.ndim == 4:
        h, w = obs.shape[1:3]
        planes = [np.broadcast_to(a[:, None, None, :], (n, h, w, a.shape[1])) for a in acts]
        return np.concatenate(frames + planes, axis=-1).astype(obs.dtype)
    return np.concatenate(frames + acts, axis=-1).astype(obs.dtype)


__all__ = ["stack_history"]
