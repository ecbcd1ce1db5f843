"""The VAE encoder's convolutions three ways, on the same frames: flax's `nn.Conv` (XLA's
convolution, what the latent observations use), patches @ kernel
(`conv_general_dilated_patches`) and nine strided slices concatenated @ kernel; each one's
largest difference from flax's latent means and its time per frame (best of `--repeats`).

    python benchmarks/encoder_conv.py                # 192 frames (12 lanes x 16 envs), 3 runs
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from synjax.vision.vae import encode_mean, encoder_params, load_encoder

ENCODER = "synjax/vision/encoders/river-procgen-64"


def patches_conv(x, kernel, bias):
    """A 3 x 3 stride-2 SAME convolution as image patches @ kernel."""
    p = jax.lax.conv_general_dilated_patches(
        x, (3, 3), (2, 2), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")
    )
    k = jnp.transpose(kernel, (2, 0, 1, 3)).reshape(-1, kernel.shape[-1])  # channel-major
    return p @ k + bias


def sliced_conv(x, kernel, bias):
    """The same convolution as nine strided slices of the padded image, concatenated @ kernel
    (SAME at stride 2 on an even size pads one row and column after)."""
    _, h, w, _ = x.shape
    xp = jnp.pad(x, ((0, 0), (0, 1), (0, 1), (0, 0)))
    cols = [xp[:, i : i + h : 2, j : j + w : 2, :] for i in range(3) for j in range(3)]
    return jnp.concatenate(cols, -1) @ kernel.reshape(-1, kernel.shape[-1]) + bias


def encoder_with(conv, enc: dict):
    def encode(frames):
        x = frames.astype(jnp.float32) / 255.0
        n = sum(1 for name in enc if name.startswith("Conv_"))
        for i in range(n):
            x = jax.nn.relu(conv(x, enc[f"Conv_{i}"]["kernel"], enc[f"Conv_{i}"]["bias"]))
        x = x.reshape(x.shape[0], -1)
        return x @ enc["mean"]["kernel"] + enc["mean"]["bias"]

    return encode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=192)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--calls", type=int, default=10, help="calls a timed run makes")
    ap.add_argument("--encoder", default=ENCODER)
    a = ap.parse_args()
    params, config = load_encoder(a.encoder)
    enc = encoder_params(params)["params"]
    shape = (a.frames, config.image_size, config.image_size, 3)
    frames = jax.random.randint(jax.random.PRNGKey(0), shape, 0, 256).astype(jnp.uint8)
    fns = {
        "flax nn.Conv": jax.jit(lambda f: encode_mean(params, f, config)),
        "patches @ kernel": jax.jit(encoder_with(patches_conv, enc)),
        "9 slices @ kernel": jax.jit(encoder_with(sliced_conv, enc)),
    }
    outs = {name: np.asarray(fn(frames)) for name, fn in fns.items()}  # compiles
    best = {name: float("inf") for name in fns}
    for _ in range(a.repeats):
        for name, fn in fns.items():  # in turns
            t = time.perf_counter()
            for _ in range(a.calls):
                fn(frames).block_until_ready()
            best[name] = min(best[name], (time.perf_counter() - t) / a.calls / a.frames)
    ref = outs["flax nn.Conv"]
    print(f"{a.frames} frames, best of {a.repeats} runs of {a.calls} calls:")
    print("| encoder | us per frame | largest difference from flax's |")
    print("|---|---:|---:|")
    for name in fns:
        print(f"| {name} | {best[name] * 1e6:.1f} | {np.abs(outs[name] - ref).max():.2e} |")


if __name__ == "__main__":
    main()
