# shellcheck shell=bash
# Source after tools/bootstrap: puts the venv first on PATH and makes it an ament prefix.
# Usage: source tools/env.sh   (uses BELT_VENV or <repo>/.venv)
_belt_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export BELT_VENV="${BELT_VENV:-$_belt_root/.venv}"
export PATH="$BELT_VENV/bin:$PATH"
export AMENT_PREFIX_PATH="$BELT_VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
# Stay on this machine unless told otherwise (docs/security.md).
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
unset _belt_root
