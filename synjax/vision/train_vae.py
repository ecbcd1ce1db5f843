"""Train the VAE on frames from random resets and save its encoder.

    python -m synjax.vision.train_vae --env River-v0 --out synjax/vision/encoders/river-v0-64
    python -m synjax.vision.train_vae --env River-procgen-v0 --env-kwargs n_rivers=100 \
        randomize=true --test-env-kwargs split=test --out DIR    # many rivers, many looks

Specification/details: docs/vision.md#vision-the-vae-encoder-and-the-latent-observation-mode
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from synjax.registry import parse_env_options
from synjax.vision.vae import (
    POSE_LABELS,
    PRESETS,
    VAEConfig,
    encode_mean,
    pose_error,
    reconstruct,
    save_encoder,
    train_vae,
    view_pose,
)


def collect_frames(key: jax.Array, env, env_params, n: int = 2000, chunk: int = 500) -> jax.Array:
    """uint8 `(n, H, W, 3)`: the rgb observations of `n` random resets, in jitted, vmapped
    chunks of `chunk` keys (the frames of one call over all n keys, in less memory)."""
    return collect_frames_and_poses(key, env, env_params, n, chunk, with_poses=False)[0]


def collect_frames_and_poses(
    key: jax.Array, env, env_params, n: int = 2000, chunk: int = 500, with_poses: bool = True
) -> tuple[jax.Array, jax.Array | None]:
    """`collect_frames` and each frame's pose, float32 `(n, len(POSE_LABELS))`: the
    `view_pose` of the reset state's `state` observation (a River env's; None for an env
    without one, or without `with_poses`)."""
    if getattr(env_params, "obs_mode", "rgb") != "rgb":
        raise ValueError(f"collect_frames needs rgb observations, got {env_params.obs_mode!r}")
    keys = jax.random.split(key, n)

    def one(k, p):
        obs, state = env.reset(k, p)
        pose = None
        if with_poses and hasattr(env, "state_vector"):
            pose = view_pose(env.state_vector(state, p))
        return obs, pose

    # the params as an argument: a bank's arrays are no program constants
    reset = jax.jit(jax.vmap(one, in_axes=(0, None)))
    parts = [reset(keys[i : i + chunk], env_params) for i in range(0, n, chunk)]
    frames = jnp.concatenate([f for f, _ in parts])
    poses = None if parts[0][1] is None else jnp.concatenate([q for _, q in parts])
    return frames, poses


def image_grid(rows: list[np.ndarray], pad: int = 2) -> np.ndarray:
    """Stack lists of (k, H, W, 3) images into one padded (rows x k) grid image (uint8)."""
    r = len(rows)
    k, h, w, _ = rows[0].shape
    out = np.full((r * (h + pad) + pad, k * (w + pad) + pad, 3), 255, np.uint8)
    for i, imgs in enumerate(rows):
        for j in range(k):
            y, x = pad + i * (h + pad), pad + j * (w + pad)
            out[y : y + h, x : x + w] = imgs[j]
    return out


def to_uint8(x) -> np.ndarray:
    x = np.asarray(x)
    if x.dtype == np.uint8:
        return x
    return np.clip(np.round(x * 255.0), 0, 255).astype(np.uint8)


def write_reconstructions(path: Path, frames, recon, n_cols: int = 12) -> None:
    """A PNG grid: pairs of rows, originals over their reconstructions."""
    import matplotlib.image

    f, r = to_uint8(frames), to_uint8(recon)
    rows = []
    for start in range(0, len(f) - n_cols + 1, n_cols):
        rows += [f[start : start + n_cols], r[start : start + n_cols]]
    matplotlib.image.imsave(path, image_grid(rows))


def write_loss_plot(path: Path, metrics: dict[str, np.ndarray]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ep = np.arange(1, len(metrics["loss"]) + 1)
    ax[0].plot(ep, metrics["loss"], label="loss")
    ax[0].plot(ep, metrics["mse"], label="reconstruction MSE")
    if np.isfinite(metrics["pose_mse"]).any():
        ax[0].plot(ep, metrics["pose_mse"], label="pose MSE")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("epoch")
    ax[0].legend()
    ax[1].plot(ep, metrics["kl"], color="C2")
    ax[1].set_xlabel("epoch")
    ax[1].set_ylabel("KL")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="River-v0", help="an env id with an rgb obs_mode")
    ap.add_argument("--out", required=True, help="output directory (the encoder goes here)")
    ap.add_argument("--preset", default="default", choices=sorted(PRESETS))
    ap.add_argument("--n-frames", type=int, default=2000)
    ap.add_argument("--epochs", type=int, default=None, help="default: the preset's")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--pose-weight",
        type=float,
        default=None,
        help="> 0: also fit the latent's first 2 dims to each frame's pose (lateral offset, "
        "sin of the heading error; CM-VAE's constrained dims) with this weight (default: the "
        "preset's, 0)",
    )
    ap.add_argument("--river-path", default=None, help="for River-file-v0")
    ap.add_argument(
        "--env-kwargs",
        nargs="*",
        default=[],
        metavar="K=V",
        help="the env's keywords (e.g. n_rivers=100 randomize=true for River-procgen-v0)",
    )
    ap.add_argument(
        "--test-env-kwargs",
        nargs="*",
        default=None,
        metavar="K=V",
        help="also report the reconstruction error on the env with these keywords instead of "
        "--env-kwargs' (e.g. split=test: rivers never trained on)",
    )
    args = ap.parse_args(argv)

    import synjax

    config: VAEConfig = PRESETS[args.preset]
    if args.epochs is not None:
        config = VAEConfig(**{**config.to_dict(), "epochs": args.epochs})
    if args.pose_weight is not None:
        config = VAEConfig(**{**config.to_dict(), "pose_weight": args.pose_weight})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kw = parse_env_options(args.env_kwargs, "--env-kwargs item")
    if args.river_path is not None:
        kw["river_path"] = args.river_path
    env, env_params = synjax.make(args.env, obs_mode="rgb", img_size=config.image_size, **kw)
    k_frames, k_train, k_show = jax.random.split(jax.random.key(args.seed), 3)

    t0 = time.perf_counter()
    fit_poses = config.pose_weight > 0
    frames, poses = jax.block_until_ready(
        collect_frames_and_poses(k_frames, env, env_params, args.n_frames, with_poses=fit_poses)
    )
    if fit_poses and poses is None:
        raise SystemExit(f"error: --pose-weight {config.pose_weight}: {args.env} has no pose")
    t_collect = time.perf_counter() - t0
    print(f"collected {frames.shape[0]} frames {frames.shape[1:]} in {t_collect:.1f} s", flush=True)

    def log(e, m):
        pose = f"  pose mse {m['pose_mse']:.4f}" if fit_poses else ""
        print(
            f"epoch {e + 1:3d}/{config.epochs}  loss {m['loss']:.5f}  mse {m['mse']:.5f}  "
            f"kl {m['kl']:.1f}{pose}  ({m['seconds']:.1f} s)",
            flush=True,
        )

    t0 = time.perf_counter()
    params, metrics = train_vae(
        k_train, frames, config, on_epoch=log, poses=poses if fit_poses else None
    )
    t_train = time.perf_counter() - t0

    save_encoder(out, params, config)
    # Held-out frames (new resets) and a slice of the training frames, for the figures.
    show, show_poses = collect_frames_and_poses(
        k_show, env, env_params, 256, chunk=256, with_poses=fit_poses
    )
    rec_eval = jax.jit(lambda x: reconstruct(params, x, config))
    mean_of = jax.jit(lambda x: encode_mean(params, x, config))

    def pose_mse(frames_, poses_) -> float | None:
        return float(pose_error(mean_of(frames_), poses_)) if fit_poses else None

    pose_heldout = pose_mse(show, show_poses)
    recon = rec_eval(show)
    mse_heldout = float(jnp.mean((recon - show.astype(jnp.float32) / 255.0) ** 2))
    recon_train = rec_eval(frames[:256])
    mse_train = float(jnp.mean((recon_train - frames[:256].astype(jnp.float32) / 255.0) ** 2))
    mse_test = pose_test = None
    if args.test_env_kwargs is not None:
        test_kw = {**kw, **parse_env_options(args.test_env_kwargs, "--test-env-kwargs item")}
        test_env, test_params = synjax.make(
            args.env, obs_mode="rgb", img_size=config.image_size, **test_kw
        )
        test, test_poses = collect_frames_and_poses(
            k_show, test_env, test_params, 256, chunk=256, with_poses=fit_poses
        )
        mse_test = float(jnp.mean((rec_eval(test) - test.astype(jnp.float32) / 255.0) ** 2))
        pose_test = pose_mse(test, test_poses)
    write_reconstructions(
        out / "reconstructions.png", np.asarray(show[:36]), np.asarray(recon[:36])
    )
    write_loss_plot(out / "loss.png", metrics)
    summary = {
        "env": args.env,
        "preset": args.preset,
        "config": config.to_dict(),
        "n_frames": int(frames.shape[0]),
        "seed": args.seed,
        "collect_seconds": t_collect,
        "train_seconds": t_train,
        "final_epoch_loss": float(metrics["loss"][-1]) if config.epochs else None,
        "final_epoch_mse": float(metrics["mse"][-1]) if config.epochs else None,
        "mse_train_frames_mean_latent": mse_train,
        "mse_heldout_frames_mean_latent": mse_heldout,
        "env_kwargs": kw,
        "test_env_kwargs": args.test_env_kwargs,
        "mse_test_env_frames_mean_latent": mse_test,
        "pose_labels": list(POSE_LABELS) if fit_poses else None,
        "pose_mse_heldout_frames": pose_heldout,
        "pose_mse_test_env_frames": pose_test,
        "epochs": {k: [float(x) for x in v] for k, v in metrics.items()},
    }
    (out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(
        f"collect {t_collect:.1f} s, train {t_train:.1f} s; reconstruction MSE (latent mean) "
        f"train {mse_train:.5f}, held-out {mse_heldout:.5f}"
        + ("" if mse_test is None else f", test env {mse_test:.5f}")
        + ("" if pose_heldout is None else f"; pose MSE held-out {pose_heldout:.4f}")
        + ("" if pose_test is None else f", test env {pose_test:.4f}")
        + f"; wrote {out}/",
        flush=True,
    )
    return summary


if __name__ == "__main__":
    main()
