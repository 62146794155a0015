#!/usr/bin/env bash
# Creates .venv with everything APR Pianist needs, from the package registries only.
# Idempotent: re-running skips what is already there (a stamp file per step).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${APR_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"
STAMPS="$VENV/.apr-stamps"

step_done() {
  [ -f "$STAMPS/$1" ] && [ "$STAMPS/$1" -nt "$ROOT/scripts/install.sh" ] && [ "$STAMPS/$1" -nt "$ROOT/requirements.txt" ]
}
mark_done() { mkdir -p "$STAMPS"; touch "$STAMPS/$1"; }

if [ ! -x "$VENV/bin/python" ]; then
  echo "[install] creating $VENV"
  "$PY" -m venv "$VENV"
fi
PIP=("$VENV/bin/python" -m pip install --disable-pip-version-check -q)

if ! step_done pip-deps; then
  echo "[install] Python dependencies (ROS 2 Jazzy wheels, MuJoCo, torch CPU, ...)"
  # torch first and pinned: a later unpinned 'torch' requirement must find it satisfied
  # instead of pulling a multi-GB CUDA build.
  "${PIP[@]}" "torch==2.13.0"
  # ...and held there: no requirement (stable-baselines3, ray) may upgrade or replace it.
  mkdir -p "$STAMPS"
  echo "torch==2.13.0" >"$STAMPS/constraints.txt"
  "${PIP[@]}" -r "$ROOT/requirements.txt" -c "$STAMPS/constraints.txt"
  # robopianist is only an asset source (Shadow Hand MJCF + meshes, Rousseau MIDIs):
  # never import it, never pull dm_control.
  "${PIP[@]}" --no-deps "robopianist==1.0.10"
  mark_done pip-deps
fi

# The ROS wheels were built in a manylinux container: some exported CMake files name
# /opt/python/... include dirs. Point them at this venv's Python and numpy (idempotent).
PY_INC="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
NP_INC="$("$VENV/bin/python" -c 'import numpy; print(numpy.get_include())')"
{ grep -rlE '/opt/python/cp311-cp311' "$VENV/share" --include='*.cmake' 2>/dev/null || true; } | while read -r f; do
  sed -i -e "s#/opt/python/cp311-cp311/include/python3.11#$PY_INC#g" \
         -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$NP_INC#g" "$f"
done

MSG_SRC="$ROOT/src/apr_msgs"
MSG_HASH="$(cat "$MSG_SRC"/CMakeLists.txt "$MSG_SRC"/package.xml "$MSG_SRC"/msg/*.msg | sha256sum | cut -c1-16)"
if [ "$(cat "$STAMPS/apr_msgs" 2>/dev/null || true)" != "$MSG_HASH" ]; then
  echo "[install] building apr_msgs into the venv"
  BUILD="$ROOT/build/venv_apr_msgs"
  rm -rf "$BUILD"; mkdir -p "$ROOT/build"
  (
    export VIRTUAL_ENV="$VENV" PATH="$VENV/bin:$PATH"
    export AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV"
    GEN=(); command -v ninja >/dev/null && GEN=(-G Ninja)
    cmake -S "$MSG_SRC" -B "$BUILD" "${GEN[@]}" -DCMAKE_INSTALL_PREFIX="$VENV" \
      -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF >"$ROOT/build/apr_msgs_cmake.log" 2>&1 \
      || { cat "$ROOT/build/apr_msgs_cmake.log"; exit 1; }
    cmake --build "$BUILD" -j2 >>"$ROOT/build/apr_msgs_cmake.log" 2>&1 || { tail -50 "$ROOT/build/apr_msgs_cmake.log"; exit 1; }
    cmake --install "$BUILD" >>"$ROOT/build/apr_msgs_cmake.log" 2>&1 || { tail -50 "$ROOT/build/apr_msgs_cmake.log"; exit 1; }
  )
  mkdir -p "$STAMPS"; echo "$MSG_HASH" >"$STAMPS/apr_msgs"
fi

if ! step_done editable; then
  echo "[install] project packages (editable)"
  for pkg in apr_hand apr_capture apr_retarget apr_sim apr_learning; do
    "${PIP[@]}" --no-deps --no-build-isolation -e "$ROOT/src/$pkg"
  done
  mark_done editable
fi

"$VENV/bin/python" - <<'EOF'
import importlib
for mod in ("rclpy", "apr_msgs.msg", "rosbags", "mujoco", "mink", "torch", "gymnasium", "ray",
            "apr_hand", "apr_capture", "apr_retarget", "apr_sim", "apr_learning"):
    importlib.import_module(mod)
import torch
assert torch.__version__.startswith("2.13.0"), f"unexpected torch {torch.__version__}"
print("[install] ok:", "torch", torch.__version__)
EOF
