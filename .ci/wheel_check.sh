#!/usr/bin/env bash
# The built wheel carries what the default paths need: installed into a fresh venv outside the
# checkout, it trains a tiny default job and steps River-v0's latent mode (the shipped VAE
# encoder, package data) from another folder. Cheap: the venv sees the checkout venv's installed
# dependencies through one path line (not that venv's .pth files, so not the editable synjax),
# the wheel goes in with --no-deps, nothing is downloaded but the wheel build's setuptools, and
# the two checks run side by side (one core each).
set -euo pipefail
cd "$(dirname "$0")/.."
# XLA without its costly LLVM optimisations, as the test suite (tests/conftest.py): these
# programs run for a moment, and their compiles are most of this check's time
export JAX_DISABLE_MOST_OPTIMIZATIONS="${JAX_DISABLE_MOST_OPTIMIZATIONS:-1}"
tmp="$(mktemp -d)"
# setuptools builds in the tree (build/, synjax.egg-info/): remove those this check creates
made=""
for d in build synjax.egg-info; do [ -e "$d" ] || made="$made $PWD/$d"; done
trap 'rm -rf "$tmp" $made' EXIT
start=$SECONDS; lap() { echo "wheel: $1 at $((SECONDS - start)) s" >&2; }
.venv/bin/python -m pip wheel --no-deps --quiet -w "$tmp/dist" .
wheel=$(ls "$tmp"/dist/synjax-*.whl); lap built
.venv/bin/python -m venv --without-pip "$tmp/venv"
deps=$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
site=$("$tmp/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
echo "$deps" >"$site/checkout-venv-deps.pth"
.venv/bin/python -m pip --python "$tmp/venv/bin/python" install --no-deps --quiet "$wheel"
lap installed; mkdir "$tmp/elsewhere" && cd "$tmp/elsewhere"
"$tmp/venv/bin/python" - "$wheel" >"$tmp/latent.log" 2>&1 <<'PY' &
import sys
import zipfile
from pathlib import Path

import jax

import synjax
from synjax.vision.latent import RIVER_V0_ENCODER

names = zipfile.ZipFile(sys.argv[1]).namelist()
shipped = [n for n in names if n.startswith("synjax/vision/encoders/river-v0-64/")]
assert any(n.endswith("vae_config.json") for n in shipped), shipped
assert Path(synjax.__file__).resolve().is_relative_to(Path(sys.prefix).resolve()), synjax.__file__
assert RIVER_V0_ENCODER.is_relative_to(Path(sys.prefix).resolve()), RIVER_V0_ENCODER
env, params = synjax.make("River-v0", obs_mode="latent")  # the shipped encoder by default
obs, state = jax.jit(env.reset)(jax.random.key(0), params)
action = env.action_space(params).sample(jax.random.key(1))
obs, state, reward, terminated, truncated, _ = jax.jit(env.step)(jax.random.key(2), state, action, params)
assert obs.shape == (128,) and bool(jax.numpy.isfinite(obs).all()), obs
print(f"wheel: {len(shipped)} encoder files; River-v0 latent step from {Path.cwd()}: reward {float(reward):.3f}")
PY
latent=$!
"$tmp/venv/bin/python" -m synjax.train --run-dir "$tmp/elsewhere/run" --total-steps 2048 --eval-interval 2048 \
  --n-seeds 1 >"$tmp/train.log" 2>&1 || { cat "$tmp/train.log"; exit 1; }
test -s "$tmp/elsewhere/run/metrics.csv" || { cat "$tmp/train.log"; echo "ci: no metrics.csv" >&2; exit 1; }
wait "$latent" || { cat "$tmp/latent.log"; exit 1; }
cat "$tmp/latent.log"
echo "wheel: default job (2048 steps, 1 seed, one evaluation) trained from $tmp/elsewhere; $((SECONDS - start)) s in all"
