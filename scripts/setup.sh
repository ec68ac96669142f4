#!/usr/bin/env bash
# One-command set-up for groot-ros: Debian packages for headless rendering, the project venv with every
# pinned dependency, and the workspace packages installed (non-editable, so ament data_files exist).
# Idempotent and fast when nothing changed: each step is skipped when its stamp is newer than its inputs.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}

# --- Debian packages: OSMesa/EGL for MuJoCo offscreen rendering, libusb for open3d's import ---------------
APT_PACKAGES=(libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libusb-1.0-0)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

# --- Python dependencies -------------------------------------------------------------------------
if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
DEPS_STAMP="$VENV/.groot-deps-installed"
if [ ! -f "$DEPS_STAMP" ] || [ requirements.txt -nt "$DEPS_STAMP" ] || [ requirements.lock -nt "$DEPS_STAMP" ] \
    || [ requirements-nodeps.txt -nt "$DEPS_STAMP" ]; then
  echo "setup: installing pinned dependencies (first run: a few minutes)"
  "$VENV/bin/pip" install -q --disable-pip-version-check -r requirements.txt -c requirements.lock 2>&1 | { grep -v "is ignored: it is neither a file nor a directory" || true; }
  "$VENV/bin/pip" install -q --disable-pip-version-check --no-deps -r requirements-nodeps.txt 2>&1 | { grep -v "is ignored: it is neither a file nor a directory" || true; }
  touch "$DEPS_STAMP"
fi

# --- The workspace packages (reinstalled whenever a file under src/ or config/ changes) -----------------
PKG_STAMP="$VENV/.groot-packages-installed"
if [ ! -f "$PKG_STAMP" ] || [ -n "$(find src config -newer "$PKG_STAMP" -type f -not -path '*/__pycache__*' -print -quit)" ]; then
  echo "setup: installing src/groot_common src/groot_perception src/groot_policy src/groot_bridge"
  "$VENV/bin/pip" install -q --disable-pip-version-check --no-deps --no-build-isolation --force-reinstall \
    src/groot_common src/groot_perception src/groot_policy src/groot_bridge 2>&1 | { grep -v "is ignored: it is neither a file nor a directory" || true; }
  rm -rf src/*/build src/*/*.egg-info
  touch "$PKG_STAMP"
fi

# --- The LIBERO venv: the paper's LIBERO scenes (robosuite 1.4.0, mujoco 3.17, numpy 2: docs/libero.md) ----------
# sim_bridge_node moves itself here for a LIBERO task; only groot_common and groot_bridge are installed in it.
LIBERO_VENV=${LIBERO_VENV:-.venv-libero}
if [ ! -x "$LIBERO_VENV/bin/python" ]; then
  echo "setup: creating $LIBERO_VENV"
  "$PYTHON" -m venv "$LIBERO_VENV"
fi
LIBERO_STAMP="$LIBERO_VENV/.groot-deps-installed"
if [ ! -f "$LIBERO_STAMP" ] || [ requirements-libero.txt -nt "$LIBERO_STAMP" ] || [ requirements-libero.lock -nt "$LIBERO_STAMP" ]; then
  echo "setup: installing the LIBERO venv's pinned dependencies (first run: a few minutes, 2 GB)"
  "$LIBERO_VENV/bin/pip" install -q --disable-pip-version-check -r requirements-libero.txt -c requirements-libero.lock 2>&1 | { grep -v "is ignored: it is neither a file nor a directory" || true; }
  touch "$LIBERO_STAMP"
fi
LIBERO_PKG_STAMP="$LIBERO_VENV/.groot-packages-installed"
if [ ! -f "$LIBERO_PKG_STAMP" ] || [ -n "$(find src/groot_common src/groot_bridge config -newer "$LIBERO_PKG_STAMP" -type f -not -path '*/__pycache__*' -print -quit)" ]; then
  echo "setup: installing src/groot_common src/groot_bridge into $LIBERO_VENV"
  "$LIBERO_VENV/bin/pip" install -q --disable-pip-version-check --no-deps --no-build-isolation --force-reinstall \
    src/groot_common src/groot_bridge 2>&1 | { grep -v "is ignored: it is neither a file nor a directory" || true; }
  rm -rf src/*/build src/*/*.egg-info
  touch "$LIBERO_PKG_STAMP"
fi
