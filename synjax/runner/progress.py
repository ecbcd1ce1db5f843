"""The progress bar between chunks: env steps per lane, steps/s over all lanes, latest returns."""

from __future__ import annotations

import numpy as np
from tqdm.auto import tqdm

from synjax.agents.config import TrainConfig
from synjax.runner.lanes import _Lanes


def _progress(config: TrainConfig, lanes: _Lanes, total: int, done: int):
    """A bar over one lane's env steps (every lane takes as many)."""
    what = (
        f"{config.method} x{config.n_seeds}"
        if len(lanes.names) == 1
        else f"{len(lanes.names)} configs, {lanes.n_real} lanes"
    )
    return tqdm(
        total=total * config.rollout_steps,
        initial=done * config.rollout_steps,
        unit="step",
        unit_scale=True,
        desc=f"{config.env_id} {what}",
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} env steps per seed "
        "[{elapsed}<{remaining}{postfix}]",
        dynamic_ncols=True,
    )


def _advance(
    bar,
    config: TrainConfig,
    lanes: _Lanes,
    n: int,
    m: dict[str, np.ndarray],
    train_s: float,
    timed: int,
) -> None:
    ret = m["mean_return"][:, -1]
    post = {"return": f"{np.nanmean(ret):.2f}" if not np.all(np.isnan(ret)) else "-"}
    ev = m.get("eval_return")
    if ev is not None and not np.all(np.isnan(ev)):
        post["eval"] = f"{np.nanmean(ev[:, ~np.all(np.isnan(ev), axis=0)][:, -1]):.2f}"
    if timed:  # over every lane, the chunks that did not compile
        rate = timed * config.rollout_steps * lanes.n_real / train_s
        post["env steps/s, all seeds"] = f"{rate:,.0f}"
    bar.set_postfix(post)
    bar.update(n * config.rollout_steps)
