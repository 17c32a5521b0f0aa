#!/usr/bin/env bash
# Build the ament_cmake interface package src/peghole_interfaces against the venv's ROS 2 Jazzy
# wheels and install it into the venv prefix (so nothing is needed at run time).
# The wheels were built in manylinux: their .cmake files name /opt/python/cp311-cp311/...;
# those paths are rewritten to this venv's Python and numpy include dirs first (idempotent).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=$(cd "${VENV:-.venv}" && pwd)
PYBIN="$VENV/bin/python3"
PYINC=$("$PYBIN" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
NPINC=$("$PYBIN" -c 'import numpy; print(numpy.get_include())')
grep -rl '/opt/python/cp311-cp311/' "$VENV/share" "$VENV/lib" --include='*.cmake' 2>/dev/null | xargs -r sed -i \
  -e "s#/opt/python/cp311-cp311/include/python3.11#$PYINC#g" \
  -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$NPINC#g" || true
BUILD=build/peghole_interfaces
mkdir -p build
# The bootstrapper sets LD_LIBRARY_PATH for Python; CMake's generators call python too.
export PATH="$VENV/bin:$PATH"
cmake -S src/peghole_interfaces -B "$BUILD" -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$VENV" \
  -DPython3_EXECUTABLE="$PYBIN" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release > "$BUILD.log" 2>&1 \
  || { cat "$BUILD.log"; exit 1; }
cmake --build "$BUILD" -j2 >> "$BUILD.log" 2>&1 || { tail -50 "$BUILD.log"; exit 1; }
cmake --install "$BUILD" >> "$BUILD.log" 2>&1 || { tail -50 "$BUILD.log"; exit 1; }
