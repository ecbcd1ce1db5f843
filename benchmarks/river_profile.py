"""Where a River step's time goes: XLA op time by component from jax.profiler traces, for
River-v0, `randomize=True` and a bank (the step_lazy program of benchmarks/river_bank.py, and
render_batch alone). How it attributes ops, and its figures: docs/benchmarks.md. On the shared
2-core machine pin it to one core: with two threads the traced op times hid the bank's cost.

    taskset -c 1 python benchmarks/river_profile.py             # all three, a 100-river bank
    taskset -c 1 python benchmarks/river_profile.py --cases canonical,looks --rounds 3
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_TRACEBACK_IN_LOCATIONS_LIMIT", "-1")  # whole stacks in the HLO

import argparse  # noqa: E402
import collections  # noqa: E402
import glob  # noqa: E402
import re  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
from jax.profiler import ProfileData  # noqa: E402
from river_looks import program  # noqa: E402  (benchmarks/: the script's folder is on sys.path)

import synjax  # noqa: E402
from synjax.envs.river.render import WorldRasters  # noqa: E402

MINE = ("render.py", "looks.py", "env.py", "bank.py", "state_obs.py", "batching.py")
# Camera stages by the innermost render.py / looks.py function.
STAGES = {
    "terrain profiles": ("_profiles", "height_nearest"),
    "terrain refinement": ("_refine", "f", "height_bilinear_packed", "height_bilinear"),
    "colour lookups": ("colour_at",),
    "bridge boxes": ("_boxes_hit", "reciprocal"),
    "a look's tables": ("look_tables", "_arctan2", "_power", "_horner", "_sky_base"),
    "shading and grading": ("render_batch", "_sun_glow", "_sine", "_noise", "_ray_components"),
}


def _frames(hlo: str) -> dict[str, list[tuple[str, str]]]:
    """Each HLO instruction's stack (innermost first) of (file, function) in synjax (every
    instruction but control flow is a key: the trace's other events, such as thread-pool
    regions, are not)."""
    files, funcs, locs, frames, section = {}, {}, {}, {}, None
    for line in hlo.splitlines():
        if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            section = line
            continue
        if section and not line.strip():
            section = None
        elif section == "FileNames":
            i, name = line.split(" ", 1)
            files[int(i)] = name.strip('"').rsplit("/", 1)[-1]
        elif section == "FunctionNames":
            i, name = line.split(" ", 1)
            funcs[int(i)] = name.strip('"').rsplit(".", 1)[-1]
        elif section == "FileLocations":
            m = re.match(r"(\d+) \{file_name_id=(\d+) function_name_id=(\d+)", line)
            if m:
                locs[int(m[1])] = (files[int(m[2])], funcs[int(m[3])])
        elif section == "StackFrames":
            m = re.match(r"(\d+) \{file_location_id=(\d+)(?: parent_frame_id=(\d+))?", line)
            if m:
                frames[int(m[1])] = (int(m[2]), int(m[3] or 0))
    stacks = {}
    for line in hlo.splitlines():
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = (?:.*?stack_frame_id=(\d+))?", line)
        # Control flow's events span the ops inside it, which have events of their own.
        if m and m[1] not in stacks and not re.search(r" (while|conditional|call)\(", line):
            frame, stack = int(m[2] or 0), []
            while frame in frames:
                loc, parent = frames[frame]
                stack.append(locs[loc])
                frame = 0 if parent == frame else parent
            stacks[m[1]] = [s for s in stack if s[0] in MINE]
    return stacks


def _component(stack: list[tuple[str, str]], camera_stages: bool) -> str:
    if not stack:
        return "other (random numbers, loop)"
    file, func = stack[0]
    if file in ("render.py", "looks.py") and not any(f == "reset_state" for _, f in stack):
        if not camera_stages:
            return "camera"
        for stage, funcs in STAGES.items():
            if func in funcs:
                return stage
        return "camera, other"
    if any(f in ("reset_state", "reset_state_to_river", "draw_look") for _, f in stack):
        return "reset (when an episode ended)"
    if any(f == "transition" for _, f in stack):
        return "rules (transition)"
    return "other (random numbers, loop)"


def _op_times(fn, args, calls: int, per: int, stacks, camera_stages: bool):
    """Op time (ms) by component of `calls` calls of `fn`, per call / `per`."""
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            for _ in range(calls):
                out = fn(*args)
            jax.block_until_ready(out)
        data = ProfileData.from_file(glob.glob(f"{d}/**/*.xplane.pb", recursive=True)[0])
    times = collections.Counter()
    for plane in data.planes:
        for line in plane.lines:
            if line.name == "python":
                continue
            for ev in line.events:
                if ev.name in stacks:  # an XLA op
                    key = _component(stacks[ev.name], camera_stages)
                    times[key] += ev.duration_ns / calls / per / 1e6
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="canonical,looks,bank")
    ap.add_argument("--rivers", type=int, default=100)
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--steps", type=int, default=40, help="steps a traced step program scans")
    ap.add_argument("--rounds", type=int, default=4)
    a = ap.parse_args()
    cases = a.cases.split(",")
    made = {
        "canonical": lambda: synjax.make("River-v0"),
        "looks": lambda: synjax.make("River-v0", randomize=True),
        "bank": lambda: synjax.make("River-procgen-v0", n_rivers=a.rivers, progress=False),
    }
    programs = {}
    for name in cases:
        env, params = made[name]()

        step = program(env, a.envs, a.steps, with_states=True)
        _, states = step(params, jax.random.PRNGKey(0))
        pos, yaw = jax.vmap(lambda s, env=env, p=params: env.river_env(s, p).camera_pose(s))(states)
        bank = getattr(params, "bank", None)

        first = jax.tree.map(lambda v: v[0], states)

        def frames(pos, yaw, rivers, looks, params, env=env, bank=bank, first=first):
            renderer = env.river_env(first, params).renderer
            world = None
            if bank is not None:  # each frame's own world
                frame = jax.tree.map(lambda v: v[rivers], bank.frame)
                world = WorldRasters(bank.height, bank.height_pairs, bank.colour, frame)
            h, w = params.img_height, params.img_width
            return renderer.render_batch(pos, yaw, h, w, world, looks)

        rivers = getattr(states, "river", np.zeros(a.envs, np.int32))
        render = jax.jit(frames)
        render_args = (pos, yaw, rivers, states.look, params)
        programs[name] = {
            "step": (step, (params, jax.random.PRNGKey(1)), 1, False),
            "camera": (render, render_args, 10, True),
        }
        for kind, (fn, args, _, _) in programs[name].items():
            hlo = fn.lower(*args).compile().as_text()
            programs[name][kind] += (_frames(hlo),)
            jax.block_until_ready(fn(*args))
    load = os.getloadavg()
    least = {(n, k): {} for n in programs for k in ("step", "camera")}
    t = time.perf_counter()
    for _ in range(a.rounds):
        for name, kinds in programs.items():
            for kind, (fn, args, calls, stages, stacks) in kinds.items():
                per = a.steps if kind == "step" else 1
                times = _op_times(fn, args, calls, per, stacks, stages)
                best = least[(name, kind)]
                for key, v in times.items():
                    best[key] = min(best.get(key, np.inf), v)
    print(
        f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; after: "
        + " ".join(f"{v:.2f}" for v in os.getloadavg())
        + f" ({time.perf_counter() - t:.0f} s of traces)"
    )
    for kind, title in (
        ("step", f"step_lazy, {a.envs} envs: op time per step (ms)"),
        ("camera", f"render_batch alone, {a.envs} frames (ms)"),
    ):
        rows = sorted(
            {k for n in programs for k in least[(n, kind)]},
            key=lambda k: -max(least[(n, kind)].get(k, 0) for n in programs),
        )
        print(f"\n{title}:\n| component | " + " | ".join(programs) + " |")
        print("|---|" + "---:|" * len(programs))
        for row in rows:
            cells = " | ".join(f"{least[(n, kind)].get(row, 0):.2f}" for n in programs)
            print(f"| {row} | {cells} |")
        totals = " | ".join(f"**{sum(least[(n, kind)].values()):.2f}**" for n in programs)
        print(f"| total | {totals} |")


if __name__ == "__main__":
    main()
