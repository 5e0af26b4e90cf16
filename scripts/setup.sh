#!/usr/bin/env bash
# Idempotent set-up for fixture-bench on a fresh Debian bookworm machine (Python 3.11, no GPU):
#  1. a Vulkan device SAPIEN accepts (Mesa lavapipe >= 24.3 from bookworm-backports when none is usable),
#  2. a virtual environment in .venv with the package and its pinned dependencies.
# Prints what it does; stops with one clear sentence when it cannot get a Vulkan device.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
PY="${PYTHON:-python3.11}"
VENV="${FIXTURE_BENCH_VENV:-$root/.venv}"

say() { printf '[setup] %s\n' "$*" >&2; }

sudo_() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }

# --- Python environment --------------------------------------------------------------------------
stamp="$VENV/.fixture-bench-installed"
want="$(cat pyproject.toml setup.py | sha1sum | cut -c1-12)"
if [ ! -x "$VENV/bin/python" ]; then
  if ! command -v "$PY" >/dev/null 2>&1; then
    echo "fixture-bench: $PY was not found; fixture-bench needs Python 3.11 (Debian bookworm: apt-get install python3.11 python3.11-venv)." >&2
    exit 3
  fi
  say "creating virtual environment $VENV"
  if ! "$PY" -m venv "$VENV" 2>/dev/null; then
    # Debian ships venv's ensurepip separately
    say "installing python3.11-venv"
    rm -rf "$VENV"
    sudo_ apt-get update -qq
    DEBIAN_FRONTEND=noninteractive sudo_ apt-get install -y -qq python3.11-venv >/dev/null
    "$PY" -m venv "$VENV"
  fi
fi
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  say "installing fixture-bench and its dependencies into $VENV (torch==2.13.0: the CPU build on this disk)"
  "$VENV/bin/python" -m pip install -q --upgrade pip
  "$VENV/bin/python" -m pip install -q -e ".[dev]"
  echo "$want" > "$stamp"
fi

# --- Vulkan --------------------------------------------------------------------------------------
vulkan_ok() { "$VENV/bin/python" -m fixture_bench.scene.vulkan_check >/dev/null 2>&1; }
if vulkan_ok; then
  say "Vulkan device OK"
else
  if [ -f /etc/debian_version ] && grep -q '^12' /etc/debian_version; then
    say "no Vulkan device SAPIEN accepts; installing Mesa lavapipe from bookworm-backports"
    list=/etc/apt/sources.list.d/fixture-bench-backports.list
    if ! grep -rqs 'bookworm-backports' /etc/apt/sources.list /etc/apt/sources.list.d/; then
      echo 'deb http://deb.debian.org/debian bookworm-backports main' | sudo_ tee "$list" >/dev/null
    fi
    sudo_ apt-get update -qq
    DEBIAN_FRONTEND=noninteractive sudo_ apt-get install -y -qq -t bookworm-backports \
      mesa-vulkan-drivers libvulkan1 >/dev/null
  fi
  if ! vulkan_ok; then
    echo "fixture-bench: no Vulkan device that SAPIEN supports was found (a GPU driver, or Mesa lavapipe >= 24.3, is needed even for state-only simulation); run '$VENV/bin/python -m fixture_bench.scene.vulkan_check' for details." >&2
    exit 3
  fi
  say "Vulkan device OK"
fi
