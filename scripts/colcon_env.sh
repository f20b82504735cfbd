# Sourced by the wrappers (scripts/fly, scripts/preflight): puts this package's colcon install on the environment, as
# `source install/setup.bash` does by hand: the interface package's Python module, its type support libraries and
# its share/ (message definitions for the recorder). Needs `root` set to the repository; a missing install is left
# to the caller (scripts/setup.sh builds it).
if [ -f "$root/install/setup.bash" ]; then
  set +u
  # shellcheck disable=SC1091
  source "$root/install/setup.bash"
  set -u
fi
