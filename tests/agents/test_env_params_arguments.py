"""The env's params enter the runner's init and chunk programs as arguments, not constants:
with a river bank, the lowered programs do not grow with the rivers
(`Trainer.with_env_params`, synjax.runner.lanes.program_env_params)."""

from __future__ import annotations

from small_run import TINY, small

from synjax.runner.checkpoints import _abstract
from synjax.runner.loop import _program


def _program_sizes(cache: str, n_rivers: int, **kw) -> tuple[int, int]:
    """The lowered init and chunk programs' text sizes for a `state` bank of `n_rivers`."""
    bank = (f"n_rivers={n_rivers}", "obs_mode=state", "world_res=1.0", f"cache_dir={cache}")
    config = small(**{**TINY, "env_id": "River-procgen-v0", "env_kwargs": bank, **kw})
    prog = _program({"ppo": config}, None)
    like = _abstract(prog.init_fn, prog.keys, prog.hp, prog.sharding)
    init = prog.init_fn.lower(prog.keys, prog.hp).as_text()
    return len(init), len(prog.chunk_fn.lower(like, prog.hp).as_text())


def test_the_programs_do_not_grow_with_the_bank(tmp_path):
    # PPO with its evaluations: the env params' route does not depend on the method
    kw = dict(eval_interval=256, n_eval_episodes=2, eval_max_steps=20)
    one, four = (_program_sizes(str(tmp_path), n, **kw) for n in (1, 4))
    # Three more rivers hold about 60k floats of rules (centre lines, widths, their samples):
    # as constants, hundreds of kB of hex; as arguments, only the shapes' digits change.
    for small_bank, large_bank in zip(one, four, strict=True):
        assert abs(large_bank - small_bank) < 2_000, (one, four)
