#!/usr/bin/env bash
# Idempotent set-up: virtual environment in .venv/, ROS 2 Jazzy wheels and the rest, colcon build.
#   scripts/setup.sh          runtime (main job)
#   scripts/setup.sh --dev    also tests, lint and type checks
# VENV=path overrides the environment folder (CI builds a fresh one).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
venv="${VENV:-$root/.venv}"
req="requirements.txt"
[ "${1:-}" = "--dev" ] && req="requirements-dev.txt"

if [ ! -x "$venv/bin/python" ]; then
  py=""
  for cand in python3.11 python3.12 python3; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(0 if sys.version_info[:2] in ((3, 11), (3, 12)) else 1)'; then
      py="$cand"; break
    fi
  done
  [ -n "$py" ] || { echo "setup: need Python 3.11 or 3.12 (ROS 2 Jazzy wheels exist only for those)" >&2; exit 1; }
  "$py" -m venv "$venv"
fi
touch "$venv/COLCON_IGNORE"
stamp="$venv/.installed-$(basename "$req")-$(cat requirements*.txt | sha1sum | cut -c1-12)"
if [ ! -f "$stamp" ]; then
  "$venv/bin/python" -m pip install -q --upgrade pip
  "$venv/bin/python" -m pip install -q -r "$req"
  touch "$stamp"
fi
# colcon build of the interface package (ament_cmake, rosidl: interfaces/bpe_quadrotor_interfaces) and of this
# package (ament_python); executables land in install/bpe_quadrotor_ros/lib/bpe_quadrotor_ros/. The wheels install
# their CMake and ament files under the environment's share/, which no setup file announces: name it here.
# shellcheck disable=SC1091
source "$venv/bin/activate"
export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
colcon build --base-paths "$root" "$root/interfaces" --build-base "$root/build" --install-base "$root/install" \
  --event-handlers console_direct- >"$root/build.log" 2>&1 || { cat "$root/build.log" >&2; echo "setup: colcon build failed" >&2; exit 1; }
echo "setup: ready (venv $venv; source $venv/bin/activate && source install/setup.bash)"
