#!/usr/bin/env bash
# Wheels of what synjax needs beyond an accelerator machine's own image (jax, numpy, matplotlib,
# tqdm and the rest are there; see the device tool's KINDS.md), pinned to the versions of the
# local .venv, saved to .whl/ (git-ignored through .git/info/exclude) to travel with a run of
# benchmarks/device_rates.py (whose docstring has the device command).
#
#     benchmarks/device_wheels.sh [PYTHON]      # default: .venv/bin/python
set -euo pipefail
cd "$(dirname "$0")/.."
py=${1:-.venv/bin/python}
names='distrax|gymnax|tyro|tfp-nightly|dm-tree|gymnasium|farama-notifications|docstring[-_]parser|typeguard|decorator|gast|flax|optax|orbax-checkpoint|chex'
mapfile -t pins < <("$py" -m pip freeze | grep -i -E "^($names)==")
n=$(tr "|" "\n" <<< "$names" | wc -l)
[ "${#pins[@]}" -eq "$n" ] || { echo "expected $n pinned packages in $py's environment, found: ${pins[*]}" >&2; exit 1; }
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo /.whl/ >> .git/info/exclude
rm -rf .whl && mkdir .whl
"$py" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 -d .whl "${pins[@]}"
ls .whl | wc -l
du -sh .whl
