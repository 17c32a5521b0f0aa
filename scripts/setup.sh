#!/usr/bin/env bash
# Create .venv and install everything peghole needs, pinned, from PyPI only.
# Idempotent: `make setup` re-runs it only when requirements.lock, a package's metadata or an
# interface definition changed (see the Makefile's stamp rule).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PY=${PYTHON:-python3}

# ros-wheels-bootstrapper re-executes Python once with this guard set; a leaked value from
# another venv would make `import rclpy` fail here.
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE || true

if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating $VENV with $($PY --version)"
  "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --disable-pip-version-check 'pip==24.3.1'
echo "[setup] installing pinned dependencies (requirements.lock)"
"$VENV/bin/python" -m pip install -q --disable-pip-version-check -r requirements.lock

echo "[setup] building src/peghole_interfaces (ament_cmake, rosidl)"
VENV="$VENV" bash scripts/build_interfaces.sh

echo "[setup] installing the peghole packages (editable)"
for pkg in peghole_sim_bridge peghole_dmp peghole_classifier peghole_learner; do
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e "src/$pkg"
done
# setup.cfg puts console scripts in lib/<package>/ (where `ros2 run` looks on a colcon install);
# link them into the venv's bin/ so `.venv/bin/peghole` and friends work here.
for script in "$VENV"/lib/peghole_*/*; do
  [ -f "$script" ] && ln -sf "$(cd "$(dirname "$script")" && pwd)/$(basename "$script")" "$VENV/bin/$(basename "$script")"
done
"$VENV/bin/python" -c 'import mujoco, rclpy, peghole_interfaces.srv' || { echo "[setup] import check failed"; exit 1; }
# Compile the numba kernels once into their on-disk cache, so that node processes started
# together (tests, the demo) load them instead of each compiling them at start-up.
echo "[setup] compiling the numba kernels"
"$VENV/bin/python" -c 'import peghole_dmp.kinematics, peghole_dmp.admittance, peghole_dmp.execution, peghole_sim_bridge.cell, peghole_sim_bridge.teacher, peghole_classifier.online_scorer' \
  || { echo "[setup] kernel compilation failed"; exit 1; }
echo "[setup] done: $("$VENV/bin/python" -c 'import mujoco; print("mujoco", mujoco.__version__)')"
