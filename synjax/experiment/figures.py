"""An experiment's figures: training curves, violins of the best weights' returns, and the
river's trajectories."""

from __future__ import annotations

import numpy as np

from synjax.experiment.spec import LABELS


def figures(spec, results, final, out) -> None:
    """curves.png (the paper's target, and the argmax target beside it where it ran) and
    violins.png (`violin_figure`)."""
    import matplotlib.pyplot as plt

    from synjax.plotting import plot_curves

    n_cols = 2 if "ppo_dynamic_bc_argmax" in results else 1
    fig, axes = plt.subplots(1, n_cols, figsize=(13, 4.5), squeeze=False)
    for ax, suffix in zip(axes[0], ("", "_argmax"), strict=False):
        curves = {}
        for name in ("ppo", "ppo_static_bc" + suffix, "ppo_dynamic_bc" + suffix):
            if name in results:
                m = results[name].metrics
                curves[LABELS[name]] = (m["env_steps"][0], m["mean_return"])
        dyn = results.get("ppo_dynamic_bc" + suffix)
        if dyn is not None:
            m = dyn.metrics
            cols = ~np.all(np.isnan(m["expert_eval_return"]), 0)
            curves[LABELS["dynamic_bc" + suffix] + " (its evaluations)"] = (
                m["env_steps"][0][cols],
                m["expert_eval_return"][:, cols],
            )
        hl = {}
        if "static_bc" in results:
            e = results["static_bc"].metrics["expert_eval_return"]
            hl[f"BC expert ({np.nanmean(e):.2f})"] = float(np.nanmean(e))
        plot_curves(ax, curves, hl)
        ax.set_ylabel("mean episodic return (last 100 episodes)")
        if spec.ylim:
            ax.set_ylim(*spec.ylim)
        target = (
            "full-distribution target (paper)" if suffix == "" else "argmax target (reference code)"
        )
        ax.set_title(f"{spec.title}, {target}")
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=120)
    plt.close(fig)
    violin_figure(spec, final, out)


def violin_figure(spec, final, out) -> None:
    """violins.png: each method's final evaluation returns (`final[name][mode]`, a list of
    episode returns, as in results.json's "final_eval"), sampled above, greedy below."""
    import matplotlib.pyplot as plt

    labels = [n for n in LABELS if n in final]
    fig, axes = plt.subplots(2, 1, figsize=(max(6, 1.5 * len(labels)), 7.5), sharex=True)
    fig.suptitle(f"{spec.title}: the best weights of each method")
    for ax, mode in zip(axes, ("sampled", "greedy"), strict=True):
        ax.violinplot([final[n][mode] for n in labels], showmeans=True, showextrema=True)
        ax.set_ylabel("episodic return")
        n_episodes = len(final[labels[0]][mode])
        ax.set_title(f"{n_episodes} evaluation episodes, {mode} actions", fontsize=10)
        ax.grid(alpha=0.3)
    ticks = [LABELS[n].replace(", ", ",\n") for n in labels]
    axes[1].set_xticks(range(1, len(labels) + 1), ticks, fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "violins.png", dpi=120)
    plt.close(fig)


def trajectory_paths(spec, policies, env, env_params, max_steps, key, n_runs=2):
    """Greedy flights of each of `spec.trajectory_methods`' best weights from the same `n_runs`
    start poses: name -> one `(steps, 2)` array of positions per start pose."""
    import jax
    import jax.numpy as jnp

    from synjax.envs.state_obs import auto_reset_step

    step = auto_reset_step(env)

    names = [m for m in spec.trajectory_methods if m in policies]
    dims = env.action_space(env_params).nvec

    def flight(fn):
        """One jitted flight (reset, then `max_steps` greedy steps) of the policy `fn`."""

        def fly(k_reset, params):  # the env params an argument: a bank's are no constants
            def body(carry, k):
                obs, state, alive = carry
                logits = fn(obs[None])[0]
                parts = jnp.split(logits, np.cumsum(dims)[:-1])
                action = jnp.stack([jnp.argmax(p) for p in parts]).astype(jnp.int32)
                obs2, state2, _, term, trunc, _ = step(k, state, action, params)
                return (obs2, state2, alive & ~(term | trunc)), (state.pos, alive)

            obs, state = env.reset(k_reset, params)  # the same start pose for every method
            init = (obs, state, jnp.bool_(True))
            return jax.lax.scan(body, init, jax.random.split(k_reset, max_steps))[1]

        return jax.jit(fly)

    flights = {name: flight(policies[name]) for name in names}
    paths = {name: [] for name in names}
    for i_run in range(n_runs):
        k_reset = jax.random.fold_in(key, i_run)
        for name in names:
            pos, alive = flights[name](k_reset, env_params)
            paths[name].append(np.asarray(pos)[np.asarray(alive)])
    return paths


def trajectory_figure(spec, paths, env, out, star_every=50) -> None:
    """trajectories.png: `paths` (`trajectory_paths`) on the top-down map, a star every
    `star_every` steps, darker the farther along."""
    import matplotlib.colors as mcolors
    import matplotlib.pyplot as plt

    from synjax.data.river_demonstrator import river_of
    from synjax.envs.river import render_topdown

    names = list(paths)
    n_runs = len(next(iter(paths.values()))) if paths else 0
    fig, axes = plt.subplots(1, n_runs, figsize=(6.5 * n_runs, 6.5), squeeze=False)
    for i_run, ax in enumerate(axes[0]):
        trajs = [np.asarray(paths[name][i_run]).reshape(-1, 2) for name in names]
        render_topdown(river_of(env), trajectories=trajs, ax=ax, labels=[LABELS[n] for n in names])
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        for traj, name in zip(trajs, names, strict=True):
            steps = np.linalg.norm(np.diff(traj, axis=0), axis=1)
            along = np.concatenate([[0.0], np.cumsum(steps)])
            idx = np.arange(0, len(traj), star_every)
            frac = along[idx] / max(along[-1], 1e-6)
            base = np.array(mcolors.to_rgb(lines[LABELS[name]].get_color()))
            colours = base[None] * (1.0 - 0.7 * frac[:, None])  # darker the farther along
            ax.scatter(
                traj[idx, 0],
                traj[idx, 1],
                marker="*",
                s=160,
                c=colours,
                edgecolors="k",
                linewidths=0.5,
                zorder=6,
            )
        ax.set_title(f"run {i_run + 1}: the same start pose, greedy best weights")
    fig.suptitle(f"{spec.title}: trajectories (a star every {star_every} steps, darker = farther)")
    fig.tight_layout()
    fig.savefig(out / "trajectories.png", dpi=110)
    plt.close(fig)
