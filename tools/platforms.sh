# shellcheck shell=bash
# The platforms the suite runs on: one place for their names, interpreters, locks and venvs.
# Sourced by tools/bootstrap, tools/lock, tools/test and tools/env.sh.
#
#   py311-np2  Python 3.11 + numpy 2 (the pip-only development machines): requirements.lock, .venv
#   py312-np1  Python 3.12 + numpy 1.26 (ROS 2 Jazzy's Ubuntu 24.04, and the Docker image):
#              requirements-py312.lock, .venv-py312; requirements-py312.constraints holds what
#              differs from the first lock (numpy's line and what follows from it)
#
# The first platform is the default of tools/bootstrap and tools/env.sh; tools/test runs all.
# tools/test runs the whole suite on the first platform and, on the others, all but the tests
# marked `long` (whole-system runs of 30 s or more: the README's main job, the short soaks, the
# excitation pipeline), which one platform after the other would take CI past its 30 minutes;
# `tools/test --platform NAME` and BELT_TEST_SIDE_BY_SIDE=1 run everything on each.

BELT_PLATFORMS=(py311-np2 py312-np1)

# belt_platform NAME: set plat_name, plat_python (X.Y), plat_lock, plat_venv (relative to the
# repository root) and plat_constraints (a file, or empty); return 1 for an unknown name.
# BELT_SECONDARY_PYTEST: what tools/test gives pytest (before the caller's arguments) on every
# platform but the first, when it runs them all one after the other.
BELT_SECONDARY_PYTEST=(-m 'not long')
belt_platform() {
  plat_name="$1"
  case "$1" in
    py311-np2)
      plat_python=3.11; plat_lock=requirements.lock; plat_venv=.venv; plat_constraints='' ;;
    py312-np1)
      plat_python=3.12; plat_lock=requirements-py312.lock; plat_venv=.venv-py312
      plat_constraints=requirements-py312.constraints ;;
    *)
      echo "unknown platform '$1' (known: ${BELT_PLATFORMS[*]})" >&2
      return 1 ;;
  esac
}

# belt_find_python X.Y: print the path of a working Python X.Y interpreter, or return 1.
# Looks at BELT_PYTHON, pythonX.Y on PATH (a pyenv shim counts only if it runs), the versions
# pyenv has installed (whether or not selected), the usual system places, and finally installs
# Debian's pythonX.Y package when running as root and apt knows one.
belt_find_python() {
  local want="$1" cand root
  local -a cands=()
  [ -n "${BELT_PYTHON:-}" ] && cands+=("$BELT_PYTHON")
  cands+=("python$want")
  [ "$want" = "$(python3 -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)" ] &&
    cands+=(python3)
  for root in "${PYENV_ROOT:-}" "$(pyenv root 2>/dev/null)" "$HOME/.pyenv"; do
    [ -n "$root" ] || continue
    # Newest patch release first.
    while IFS= read -r cand; do cands+=("$cand"); done < <(
      ls -d "$root/versions/$want".*/bin/"python$want" 2>/dev/null | sort -V -r)
  done
  cands+=("/usr/local/bin/python$want" "/usr/bin/python$want")
  for cand in "${cands[@]}"; do
    # The interpreter's own path (not a shim's), if it is X.Y and has venv.
    if "$cand" -c "import sys, venv; sys.exit(sys.version_info[:2] != (${want/./, }))" \
         >/dev/null 2>&1 </dev/null; then
      "$cand" -c 'import sys; print(sys.executable)' </dev/null
      return 0
    fi
  done
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    if ! apt-cache show "python$want" >/dev/null 2>&1; then
      apt-get update -qq >&2 || true
    fi
    if [ -n "$(apt-cache policy "python$want" 2>/dev/null | sed -n 's/^ *Candidate: //p' |
               grep -v '(none)')" ]; then
      echo "bootstrap: installing python$want with apt-get" >&2
      if DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "python$want" \
           "python$want-venv" >&2 && "/usr/bin/python$want" -c 'import venv' 2>/dev/null; then
        echo "/usr/bin/python$want"
        return 0
      fi
    fi
  fi
  return 1
}

# belt_strip_venvs VAR: remove every platform's venv of this repository from the
# colon-separated variable VAR (PATH, AMENT_PREFIX_PATH), so that one platform never sees
# another's executables or message packages.
belt_strip_venvs() {
  local var="$1" root="$2" p out='' entry skip name
  local IFS=':'
  for entry in ${!var:-}; do
    skip=0
    for name in "${BELT_PLATFORMS[@]}"; do
      # In a subshell: the caller's plat_* variables stay as they are.
      p="$root/$(belt_platform "$name" && echo "$plat_venv")"
      if [ "$entry" = "$p" ] || [ "$entry" = "$p/bin" ]; then skip=1; fi
    done
    [ "$skip" = 1 ] || out="${out:+$out:}$entry"
  done
  printf -v "$var" '%s' "$out"
}
