#!/usr/bin/env bash
# Idempotent set-up: a Python environment with ROS 2 Jazzy, torch and the rest, then `colcon build`.
#
# Two modes, chosen by what is sourced:
#   - ROS_DISTRO=jazzy (a stock ROS 2 Jazzy install): .venv sees the system's ROS
#     (--system-site-packages) and gets only requirements/python.txt.
#   - nothing sourced: .venv gets ROS 2 Jazzy from PyPI wheels (requirements/wheels.txt),
#     the wheels' CMake export defect is fixed inside .venv, and .venv is made a
#     colcon underlay (local_setup.*), so install/setup.bash chains to it.
# A second run with nothing changed only compares two hashes (seconds).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
REQ="$ROOT/requirements"
cd "$ROOT"
mkdir -p "$ROOT/log"
exec 9>"$ROOT/log/.bootstrap.lock"
flock 9

say() { printf 'bootstrap: %s\n' "$*"; }
die() { printf 'bootstrap: error: %s\n' "$*" >&2; exit 1; }

# ---- mode and tools --------------------------------------------------------
if [ -n "${ROS_DISTRO:-}" ] && [ "${ROS_DISTRO}" != "jazzy" ]; then
  die "ROS_DISTRO=${ROS_DISTRO} is sourced; this project needs ROS 2 Jazzy: open a shell without it, or source /opt/ros/jazzy/setup.bash"
fi
if [ "${ROS_DISTRO:-}" = "jazzy" ]; then
  MODE=system
  PY="$(command -v python3 || true)"
  [ -n "$PY" ] || die "no python3 on PATH: install it with ROS 2 Jazzy (apt install python3-venv)"
else
  MODE=wheels
  PY="$(command -v python3.11 || true)"
  if [ -z "$PY" ] && command -v python3 >/dev/null 2>&1; then
    if python3 -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then PY="$(command -v python3)"; fi
  fi
  [ -n "$PY" ] || die "Python 3.11 not found (the ROS 2 Jazzy wheels exist for 3.11 only): install python3.11, or source a stock ROS 2 Jazzy (/opt/ros/jazzy/setup.bash) first"
fi
command -v cmake >/dev/null 2>&1 || die "no cmake on PATH (sea_msgs is built with CMake): apt-get install cmake"
command -v c++ >/dev/null 2>&1 || command -v g++ >/dev/null 2>&1 || die "no C++ compiler on PATH (rosidl generates C/C++ type support): apt-get install build-essential"
command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1 || die "no C compiler on PATH: apt-get install build-essential"
"$PY" -c 'import venv, ensurepip' 2>/dev/null || die "$PY has no venv/ensurepip module: apt-get install python3-venv"

# ---- the Python environment -------------------------------------------------
if [ "$MODE" = wheels ]; then REQS=("$REQ/wheels.txt" "$REQ/python.txt"); else REQS=("$REQ/python.txt"); fi
WANT="$(cat "$REQ/constraints.txt" "${REQS[@]}" | sha256sum | cut -c1-16)-$MODE-$("$PY" -c 'import sys; print(sys.version.split()[0])')"
STAMP="$VENV/.sea-bootstrap"

if [ "$(cat "$STAMP" 2>/dev/null || true)" != "$WANT" ]; then
  T0=$(date +%s)
  rm -f "$STAMP"
  if [ ! -x "$VENV/bin/python" ]; then
    say "creating $VENV ($MODE mode, $("$PY" --version))"
    if [ "$MODE" = system ]; then "$PY" -m venv --system-site-packages "$VENV"; else "$PY" -m venv "$VENV"; fi
  fi
  say "installing pinned packages (first run: about 2 minutes)"
  LOG="$VENV/pip-install.log"
  set +e
  "$VENV/bin/python" -m pip install --disable-pip-version-check --no-input \
      -c "$REQ/constraints.txt" $(printf -- '-r %s ' "${REQS[@]}") >"$LOG" 2>&1
  RC=$?
  set -e
  if [ $RC -ne 0 ]; then
    grep -v '^WARNING: Location' "$LOG" | tail -n 15 >&2
    die "pip install failed (full log: $LOG); nothing is marked installed: fix the cause above and run the same make command again"
  fi
  if [ "$MODE" = wheels ]; then
    "$VENV/bin/python" "$ROOT/tools/venv_underlay.py" "$VENV" || die "could not make $VENV a ROS underlay (tools/venv_underlay.py failed)"
  fi
  echo "$WANT" >"$STAMP"
  say "environment ready in $(( $(date +%s) - T0 )) s"
fi

# ---- build the workspace ----------------------------------------------------
if [ "$MODE" = wheels ]; then
  # shellcheck disable=SC1091
  . "$VENV/local_setup.sh"
else
  export PATH="$VENV/bin:$PATH" VIRTUAL_ENV="$VENV"
fi
# --symlink-install: Python sources and config files are linked, so only what changes the
# build itself (manifests, setup files, interfaces, the list of config files) asks for a rebuild.
SRC_HASH="$( { find src -type f \( -name package.xml -o -name setup.py -o -name setup.cfg -o -name CMakeLists.txt \
      -o -name '*.msg' -o -name '*.srv' -o -path '*/resource/*' \) -print0 | sort -z | xargs -0 sha256sum;
    ls config; sha256sum colcon.meta tools/venv_underlay.py; } | sha256sum | cut -c1-16)"
BUILD_STAMP="$ROOT/install/.sea-build"
if [ "$(cat "$BUILD_STAMP" 2>/dev/null || true)" != "$SRC_HASH-$WANT" ]; then
  T0=$(date +%s)
  say "colcon build"
  rm -f "$BUILD_STAMP"
  mkdir -p "$ROOT/log"
  if ! "$VENV/bin/python" -m colcon build --symlink-install --base-paths src --event-handlers console_cohesion- summary+ \
        >"$ROOT/log/.colcon-build.out" 2>&1 </dev/null; then
    tail -n 40 "$ROOT/log/.colcon-build.out" >&2 || true
    die "colcon build failed (full output: log/.colcon-build.out and log/latest_build/)"
  fi
  echo "$SRC_HASH-$WANT" >"$BUILD_STAMP"
  say "built in $(( $(date +%s) - T0 )) s; in a new shell: source install/setup.bash"
fi

# ---- the browser of the console's browser test (make test asks for it) ----------------------
# Debian's chromium and chromium-driver (Selenium drives the system browser; nothing is downloaded
# at test time). Installed with apt when missing and running as root (CI), else one line says how.
if [ "${SEA_NEED_BROWSER:-0}" = 1 ] && ! { command -v chromium && command -v chromedriver; } >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    say "installing chromium and chromium-driver for the console's browser test (about a minute)"
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver; } \
        >"$ROOT/log/.apt-browser.out" 2>&1 \
      || die "apt-get install chromium chromium-driver failed (output: log/.apt-browser.out)"
  else
    die "the console's browser test needs Chromium: run 'sudo apt-get install -y chromium chromium-driver', then make test again"
  fi
fi

# ---- the `ros2` verbs on a wheel install ---------------------------------------
# The wheels ship no ros2cli: install our stand-in, and only where no real `ros2` exists.
SHIM_TEXT="#!/usr/bin/env bash
# sea-ros2-shim: the ros2 verbs this project uses, for installs without ros2cli (see docs/cli.md).
exec \"$VENV/bin/python\" -m sea_cli.ros2 \"\$@\""
# Written when missing, and rewritten when it is ours but out of date (a module moved); a real ros2 stays.
if [ "$MODE" = wheels ] && { [ ! -e "$VENV/bin/ros2" ] || { grep -q sea-ros2-shim "$VENV/bin/ros2" 2>/dev/null &&
    [ "$(cat "$VENV/bin/ros2")" != "$SHIM_TEXT" ]; }; }; then
  printf '%s\n' "$SHIM_TEXT" >"$VENV/bin/ros2"
  chmod +x "$VENV/bin/ros2"
fi
