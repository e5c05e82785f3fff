# shellcheck shell=bash
# Source after tools/bootstrap: puts the platform's venv first on PATH and makes it an ament
# prefix (any other platform's venv of this repository is taken off both first).
# Usage: source tools/env.sh   (the platform is BELT_PLATFORM, e.g. `export BELT_PLATFORM=py312-np1`
# first; default py311-np2, see tools/platforms.sh; BELT_VENV, if set, names the venv instead)
_belt_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=tools/platforms.sh
source "$_belt_root/tools/platforms.sh"
if belt_platform "${BELT_PLATFORM:-${BELT_PLATFORMS[0]}}"; then
  export BELT_PLATFORM="$plat_name"
  _belt_venv="${BELT_VENV:-$_belt_root/$plat_venv}"
  belt_strip_venvs PATH "$_belt_root"
  belt_strip_venvs AMENT_PREFIX_PATH "$_belt_root"
  export PATH="$_belt_venv/bin:$PATH"
  export AMENT_PREFIX_PATH="$_belt_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
fi
# Stay on this machine unless told otherwise (docs/security.md).
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
unset _belt_root _belt_venv plat_name plat_python plat_lock plat_venv plat_constraints
