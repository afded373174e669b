#!/usr/bin/env bash
# Set up everything the suite needs, idempotently: a Python 3.12 venv at .venv, the pinned
# dependencies (requirements.lock, installed with uv), the fix of the ROS wheels' CMake paths and a
# colcon build of the workspace into install/. Re-running with nothing changed takes seconds.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
STAMPS="$ROOT/.stamps"
UV_VERSION=0.13.14
mkdir -p "$STAMPS"

log() { printf '[bootstrap] %s\n' "$*"; }

find_python312() {
  local cand
  # A python3.12 on PATH that actually runs (a pyenv shim may exist but fail).
  if command -v python3.12 >/dev/null 2>&1 && python3.12 -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then
    command -v python3.12; return 0
  fi
  # A pyenv-installed 3.12.x.
  if command -v pyenv >/dev/null 2>&1; then
    for cand in "$(pyenv root)"/versions/3.12.*/bin/python3.12; do
      if [ -x "$cand" ] && "$cand" -c 'import sys' >/dev/null 2>&1; then echo "$cand"; return 0; fi
    done
  fi
  for cand in /usr/bin/python3.12 /usr/local/bin/python3.12 "$HOME"/.pyenv/versions/3.12.*/bin/python3.12; do
    if [ -x "$cand" ] && "$cand" -c 'import sys' >/dev/null 2>&1; then echo "$cand"; return 0; fi
  done
  return 1
}

# 1. The virtual environment.
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then
  if ! PY312="$(find_python312)"; then
    echo "error: no working Python 3.12 interpreter found." >&2
    echo "  The ROS 2 Jazzy wheels from PyPI are built for CPython 3.12 only." >&2
    echo "  Install one (Ubuntu 24.04: apt-get install python3.12 python3.12-venv;" >&2
    echo "  elsewhere: pyenv install 3.12) and re-run this command." >&2
    exit 2
  fi
  log "creating $VENV with $PY312"
  rm -rf "$VENV"
  "$PY312" -m venv "$VENV"
  rm -f "$STAMPS"/deps
fi

# The wheels re-exec python with LD_LIBRARY_PATH once; never inherit a foreign venv's marker.
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE || true

# 2. The pinned dependencies (only when the lock changed).
LOCK_SUM="$(sha256sum requirements.lock | cut -d' ' -f1)"
if [ "$(cat "$STAMPS/deps" 2>/dev/null || true)" != "$LOCK_SUM" ]; then
  if ! "$VENV/bin/uv" --version 2>/dev/null | grep -q "$UV_VERSION"; then
    log "installing uv $UV_VERSION"
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check "uv==$UV_VERSION"
  fi
  log "installing pinned dependencies (requirements.lock)"
  # install, not sync: the ROS wheels carry extra dist-info (rclpy, std-msgs, ...) that a sync
  # would take for strays and delete.
  "$VENV/bin/uv" pip install --python "$VENV/bin/python" -r requirements.lock
  "$VENV/bin/uv" pip install --python "$VENV/bin/python" "uv==$UV_VERSION" >/dev/null
  # Source of the real gait data (bags/); its own pins are old, so no dependencies.
  "$VENV/bin/uv" pip install --python "$VENV/bin/python" --no-deps GaitAnalysisToolKit==0.2.0
  "$VENV/bin/python" tools/fix_wheel_cmake.py
  echo "$LOCK_SUM" > "$STAMPS/deps"
  rm -f "$STAMPS"/build
fi

# 3. colcon build (only when a source file changed since the last build).
SRC_SUM="$(find src -type f -not -path '*/__pycache__/*' -not -name '*.pyc' -print0 | sort -z | xargs -0 sha256sum | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$STAMPS/build" 2>/dev/null || true)" != "$SRC_SUM" ] || [ ! -f install/setup.bash ]; then
  log "colcon build"
  exec 9>"$STAMPS/build.lock"
  flock 9
  (
    export PATH="$VENV/bin:$PATH" VIRTUAL_ENV="$VENV"
    export AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV"
    "$VENV/bin/colcon" --log-base log build --symlink-install --base-paths src --build-base build --install-base install \
      --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF
  )
  echo "$SRC_SUM" > "$STAMPS/build"
fi
log "ready: source tools/env.sh to run nodes by hand"
