#!/usr/bin/env bash
# Make .venv with a Python >= 3.12 and install synjax into it (editable).
#
#   ./bootstrap.sh                 # the package
#   ./bootstrap.sh test            # with an extra (here: the test tools)
#   ./bootstrap.sh --print-python  # only say which interpreter would be used
#
# The interpreter, first found: $SYNJAX_PYTHON; python3.12, python3.13, python3 or python on
# the PATH, when it runs and is >= 3.12 (a pyenv shim of a version that is installed but not
# selected does not run); pyenv's installed 3.12+ versions (3.12 first), even when the global
# version is older. An existing .venv on an older Python is recreated. The README's commands
# and .ci/run both go through this script, so they cannot drift apart.
set -euo pipefail
cd "$(dirname "$0")"

MIN_MINOR=12  # jax 0.11 needs Python >= 3.12

runs_new_enough() {
  "$1" -c "import sys; sys.exit(0 if sys.version_info >= (3, $MIN_MINOR) else 1)" \
    >/dev/null 2>&1
}

find_python() {
  local candidate version root
  if [ -n "${SYNJAX_PYTHON:-}" ]; then
    if runs_new_enough "$SYNJAX_PYTHON"; then echo "$SYNJAX_PYTHON"; return 0; fi
    echo "error: SYNJAX_PYTHON=$SYNJAX_PYTHON is not a Python >= 3.$MIN_MINOR that runs" >&2
    return 1
  fi
  for candidate in python3.12 python3.13 python3 python; do
    if command -v "$candidate" >/dev/null 2>&1 && runs_new_enough "$candidate"; then
      command -v "$candidate"
      return 0
    fi
  done
  if command -v pyenv >/dev/null 2>&1; then
    root="$(pyenv root)"
    # Installed 3.12+ versions, the oldest minor first (3.12 is what synjax is tested on).
    for version in $(pyenv versions --bare 2>/dev/null |
                     grep -E '^3\.(1[2-9]|[2-9][0-9])(\.[0-9]+)?$' | sort -t. -k2,2n -k3,3nr); do
      candidate="$root/versions/$version/bin/python"
      if runs_new_enough "$candidate"; then echo "$candidate"; return 0; fi
    done
  fi
  cat >&2 <<EOF
error: synjax needs Python >= 3.$MIN_MINOR (jax 0.11 requires it), and none was found
(tried \$SYNJAX_PYTHON, python3.12, python3.13, python3, python, and pyenv's versions).
Install one, e.g. 'sudo apt install python3.12 python3.12-venv', 'pyenv install 3.12', or
from python.org, then run this again (or set SYNJAX_PYTHON=/path/to/python3.12).
EOF
  return 1
}

if [ "${1:-}" = "--print-python" ]; then
  find_python
  exit
fi
extras="${1:-}"

# A new .venv is installed without byte-compiling (pip would compile one file at a time, all
# 10k of them), then what synjax, its CLIs and its tests import is byte-compiled by importing
# it once with bytecode writing on: about a third of the files, in a third of the time
# compileall takes on every core, so that processes that may not write bytecode
# (PYTHONDONTWRITEBYTECODE) do not compile them again each. An existing .venv is updated by pip
# alone, which compiles what it installs.
compile_flag=""
if [ -x .venv/bin/python ] && runs_new_enough .venv/bin/python; then
  echo "bootstrap: using .venv ($(.venv/bin/python --version))"
else
  compile_flag="--no-compile"
  python="$(find_python)"
  if [ -e .venv ]; then
    echo "bootstrap: .venv is not a working Python >= 3.$MIN_MINOR; recreating it"
  fi
  echo "bootstrap: creating .venv with $python ($("$python" --version))"
  if ! "$python" -m venv --clear .venv; then
    echo "error: '$python -m venv' failed; on Debian/Ubuntu install python3.X-venv" >&2
    exit 1
  fi
fi
target="."
[ -z "$extras" ] || target=".[$extras]"
# A new .venv gets its packages from uv (pip fetches it into the venv): it resolves and
# downloads in parallel, about ten times faster than pip here, and like pip it does not
# byte-compile. Without uv (an offline mirror that lacks it) or when it fails, pip does it.
if [ -n "$compile_flag" ] && .venv/bin/pip install --quiet uv >/dev/null 2>&1 &&
   .venv/bin/uv pip install --python .venv/bin/python -e "$target"; then
  :
else
  .venv/bin/pip install $compile_flag -e "$target"
fi
if [ -n "$compile_flag" ]; then
  # Modules of extras that are not installed are skipped.
  PYTHONDONTWRITEBYTECODE= .venv/bin/python - <<'EOF' || true
import importlib

for name in (
    "synjax.train", "synjax.evaluate", "synjax.runner", "synjax.envs", "synjax.gymnasium",
    "synjax.teleop", "synjax.experiment", "synjax.vision.train_vae", "synjax.vision.latent",
    "pytest", "xdist", "hypothesis", "selenium.webdriver", "gymnasium", "tensorboardX", "wandb",
    "matplotlib.pyplot", "PIL.Image", "scipy.stats",
):
    try:
        importlib.import_module(name)
    except Exception:
        pass
EOF
fi
