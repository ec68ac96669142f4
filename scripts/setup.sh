#!/usr/bin/env bash
# One-command set-up for groot-ros: Debian packages for headless rendering, the project venv with every
# pinned dependency, and the workspace packages installed (non-editable, so ament data_files exist).
# Idempotent and fast when nothing changed: each step is skipped when its stamp is newer than its inputs.
set -euo pipefail
cd "$(dirname "$0")/.."
# One set-up at a time: two make targets started together (make eval beside make reproduce) each reinstalled the
# same packages and left the venv without one of them (groot_policy, measured).
exec 9>.setup.lock
if command -v flock >/dev/null; then flock 9; fi
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}

# --- Debian packages: OSMesa/EGL for MuJoCo offscreen rendering, libusb for open3d's import, cmake and g++ for
# building tf2_msgs ------------------------------------------------------------------------------------------
APT_PACKAGES=(libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libusb-1.0-0 cmake g++)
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

# --- The venvs -------------------------------------------------------------------------------------
FILTER="is ignored: it is neither a file nor a directory"   # pip's notice about the local registry mirrors
pip_quiet() { "$@" 2>&1 | { grep -v "$FILTER" || true; }; }

# venv VENV WHAT REQUIREMENTS LOCK NODEPS PACKAGES...: create VENV; install its pinned dependencies (and NODEPS, a
# requirements file installed without dependencies, or "") when a requirements file is newer than the stamp; and
# the workspace PACKAGES (non-editable) whenever a file under them or config/ changed.
venv() {
  local venv=$1 what=$2 requirements=$3 lock=$4 nodeps=$5; shift 5
  if [ ! -x "$venv/bin/python" ]; then
    echo "setup: creating $venv"
    "$PYTHON" -m venv "$venv"
  fi
  local deps_stamp="$venv/.groot-deps-installed"
  if [ ! -f "$deps_stamp" ] || [ "$requirements" -nt "$deps_stamp" ] || [ "$lock" -nt "$deps_stamp" ] \
      || { [ -n "$nodeps" ] && [ "$nodeps" -nt "$deps_stamp" ]; }; then
    echo "setup: installing the pinned dependencies of $what (first run: a few minutes)"
    pip_quiet "$venv/bin/pip" install -q --disable-pip-version-check -r "$requirements" -c "$lock"
    [ -z "$nodeps" ] || pip_quiet "$venv/bin/pip" install -q --disable-pip-version-check --no-deps -r "$nodeps"
    touch "$deps_stamp"
  fi
  local packages_stamp="$venv/.groot-packages-installed"
  if [ ! -f "$packages_stamp" ] || [ -n "$(find "$@" config -newer "$packages_stamp" -type f -not -path '*/__pycache__*' -print -quit)" ]; then
    echo "setup: installing $* into $venv"
    pip_quiet "$venv/bin/pip" install -q --disable-pip-version-check --no-deps --no-build-isolation --force-reinstall "$@"
    rm -rf src/*/build src/*/*.egg-info
    touch "$packages_stamp"
  fi
}

# The project venv: torch (CPU), ROS 2 wheels, robosuite 1.5, the four packages. requirements-nodeps.txt: robomimic,
# without the torchvision it declares (none for this torch).
venv "$VENV" "the project venv" requirements.txt requirements.lock requirements-nodeps.txt \
  src/groot_common src/groot_perception src/groot_policy src/groot_bridge
# tf2_msgs, not among the PyPI ROS wheels, built from its definition (interfaces/) into the project venv: the
# camera's extrinsics also go out on /tf_static, where RViz and Foxglove look (scripts/build_interfaces.sh).
INTERFACES_STAMP="$VENV/.groot-interfaces-installed"
if [ ! -f "$INTERFACES_STAMP" ] || [ -n "$(find interfaces requirements-rosidl.txt -newer "$INTERFACES_STAMP" -type f -print -quit)" ]; then
  echo "setup: building interfaces/ (tf2_msgs) into $VENV (cmake; first run: a minute)"
  bash scripts/build_interfaces.sh "$VENV"
  touch "$INTERFACES_STAMP"
fi
# The LIBERO venv: the paper's LIBERO scenes (robosuite 1.4.0, mujoco 3.17, numpy 2: docs/libero.md).
# sim_bridge_node moves itself here for a LIBERO task; only groot_common and groot_bridge are installed in it.
LIBERO_VENV=${LIBERO_VENV:-.venv-libero}
venv "$LIBERO_VENV" "the LIBERO venv (2 GB)" requirements-libero.txt requirements-libero.lock "" \
  src/groot_common src/groot_bridge
