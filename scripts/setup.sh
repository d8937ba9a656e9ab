#!/usr/bin/env bash
# Install simreal and what it needs on a fresh Debian machine (idempotent).
#   scripts/setup.sh          the package: EGL/Mesa for headless rendering, g++ for torch.compile, torch (CPU), simreal
#   scripts/setup.sh --test   also the test extra and Debian's chromium for the dashboard test
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
with_test=0
[ "${1:-}" = "--test" ] && with_test=1

# MuJoCo's and PyBullet's headless renderers need EGL, through Mesa when there is no GPU.
pkgs=(libegl1 libegl-mesa0 libgl1-mesa-dri libgles2)
# torch.compile (simreal train --compile) generates C++ kernels on a CPU: it needs a C++ compiler.
pkgs+=(g++)
[ $with_test = 1 ] && pkgs+=(chromium)
missing=()
for p in "${pkgs[@]}"; do dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# torch first, pinned, so that the project's "torch>=2.4" installs nothing more (a CPU build here).
$PY -m pip install -q --disable-pip-version-check "torch==2.13.0"
if [ $with_test = 1 ]; then
  $PY -m pip install -q --disable-pip-version-check ".[test]"
else
  $PY -m pip install -q --disable-pip-version-check .
fi
echo "setup: done ($($PY -c 'import importlib.metadata as m; print("simreal", m.version("simreal"))'))"
