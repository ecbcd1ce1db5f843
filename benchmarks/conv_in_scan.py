"""Why the CNN torso uses `PatchConv`: a conv gradient inside a `lax.scan` on XLA:CPU.

    python benchmarks/conv_in_scan.py [--batch 64] [--steps 8]

Times one gradient of the actor-critic's CNN on a minibatch of 64 x 64 images, jitted alone and
as the body of a `lax.scan` (as in PPO's epochs), with flax's `nn.Conv` and with `PatchConv`
(strided slices + one dot, the same parameters and outputs). Best of 2 after a warm-up; every
case is measured in the same process, side by side.
"""

from __future__ import annotations

import argparse
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from synjax.agents import networks


class ConvTorso(nn.Module):
    """`networks.CNNTorso` with flax's `nn.Conv` (the reference)."""

    channels: tuple[int, ...] = (16, 32, 32)

    @nn.compact
    def __call__(self, x):
        x = x.astype(jnp.float32) / 255.0
        for c in self.channels:
            x = nn.relu(nn.Conv(c, (3, 3), strides=(2, 2))(x))
        return nn.relu(nn.Dense(256)(x.reshape(x.shape[0], -1)))


def timings(torso: nn.Module, batch: int, steps: int) -> tuple[float, float]:
    """(seconds per gradient alone, seconds per gradient inside a scan)."""
    head = nn.Sequential([torso, nn.Dense(12)])
    x = jax.random.randint(jax.random.key(0), (batch, 64, 64, 3), 0, 256).astype(jnp.uint8)
    params = head.init(jax.random.key(1), x[:1])
    loss = lambda p, x: jnp.mean(head.apply(p, x) ** 2)
    alone = jax.jit(jax.grad(loss))

    @jax.jit
    def scanned(p, xs):
        def body(p, x):
            return jax.tree.map(lambda a, g: a - 1e-4 * g, p, jax.grad(loss)(p, x)), None

        return jax.lax.scan(body, p, xs)[0]

    xs = jnp.stack([x] * steps)

    def best(f, *a):
        jax.block_until_ready(f(*a))
        out = float("inf")
        for _ in range(2):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*a))
            out = min(out, time.perf_counter() - t0)
        return out

    return best(alone, params, x), best(scanned, params, xs) / steps


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=8)
    args = ap.parse_args(argv)
    print("| torso | gradient alone (ms) | inside lax.scan (ms) | scan / alone |")
    print("|---|---:|---:|---:|")
    for name, torso in (("nn.Conv", ConvTorso()), ("PatchConv (ours)", networks.CNNTorso())):
        a, s = timings(torso, args.batch, args.steps)
        print(f"| {name} | {a * 1e3:,.0f} | {s * 1e3:,.0f} | {s / a:.1f}x |", flush=True)
    print(
        f"\nbatch {args.batch} images 64 x 64, jax {jax.__version__}, {jax.devices()[0].platform}, "
        f"numpy {np.__version__}"
    )


if __name__ == "__main__":
    main()
