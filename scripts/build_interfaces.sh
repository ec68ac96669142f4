#!/usr/bin/env bash
# Build the interface packages the PyPI ROS 2 wheels lack (tf2_msgs: /tf_static, which RViz and Foxglove read)
# from their definitions in interfaces/ and install them into the venv: Python modules into its site-packages,
# libraries into its lib/ (which the wheels' bootstrapper puts on LD_LIBRARY_PATH), share/ into its share/ (the
# ament index). Usage: scripts/build_interfaces.sh [VENV]. On a stock ROS 2 install these packages are there.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=$(cd "${1:-.venv}" && pwd)
FILTER="is ignored: it is neither a file nor a directory"
"$VENV/bin/pip" install -q --disable-pip-version-check -r requirements-rosidl.txt -c requirements.lock 2>&1 \
  | { grep -v "$FILTER" || true; }
# The wheels' CMake exports name the include folders of the interpreter they were built with (inside their build
# image): point them at this venv's Python and numpy headers.
BUILT=/opt/python/cp311-cp311
NUMPY_INCLUDE=$("$VENV/bin/python" -c 'import numpy; print(numpy.get_include())')
PYTHON_INCLUDE=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
{ grep -rl "$BUILT" "$VENV"/share/*/cmake/ 2>/dev/null || true; } | xargs -r sed -i \
  "s#$BUILT/lib/python3.11/site-packages/numpy/_core/include#$NUMPY_INCLUDE#g; s#$BUILT/include/python3.11#$PYTHON_INCLUDE#g"
WORK=build/interfaces
rm -rf "$WORK"
mkdir -p "$WORK/src"
cp -r interfaces/* "$WORK/src/"
(
  cd "$WORK"
  export PATH="$VENV/bin:$PATH" AMENT_PREFIX_PATH="$VENV"
  colcon --log-base log build --event-handlers console_cohesion- --cmake-args -DCMAKE_PREFIX_PATH="$VENV" \
    -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF > build.log 2>&1 \
    || { tail -30 build.log >&2; echo "build_interfaces: colcon build failed (log: $WORK/build.log)" >&2; exit 1; }
)
SITE=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
for package in "$WORK"/install/*/; do
  name=$(basename "$package")
  cp "$package"/lib/*.so "$VENV/lib/"
  rm -rf "${SITE:?}/$name"
  cp -r "$package"/lib/python3.11/site-packages/"$name" "$SITE/"
  mkdir -p "$VENV/share/$name"
  cp -r "$package"/share/"$name"/msg "$package"/share/"$name"/package.xml "$VENV/share/$name/"
  cp -r "$package"/share/ament_index/resource_index/. "$VENV/share/ament_index/resource_index/"
done
rm -rf "$WORK"
echo "build_interfaces: $(ls interfaces | tr '\n' ' ')installed into $VENV"
