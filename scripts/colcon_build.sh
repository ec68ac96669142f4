#!/usr/bin/env bash
# colcon build of the workspace with the project venv (ROS 2 from PyPI wheels): gives the install/<pkg>/lib/<pkg>/
# layout that `ros2 run` uses. Usage: scripts/colcon_build.sh [BUILD_BASE INSTALL_BASE]
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
BUILD_BASE=${1:-build}
INSTALL_BASE=${2:-install}
export PATH="$(cd "$VENV/bin" && pwd):$PATH"
export AMENT_PREFIX_PATH="$(cd "$VENV" && pwd)${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export PYTHONDONTWRITEBYTECODE=1
colcon --log-base "${BUILD_BASE}/colcon-log" build --base-paths src --build-base "$BUILD_BASE" \
  --install-base "$INSTALL_BASE" --event-handlers console_cohesion- summary+
