#!/usr/bin/env bash
# Set up the development environment of march_ros, idempotently and without
# prompts (works on a fresh clone, in CI with CI=true and no stdin):
#   1. create .venv at the repo root with python3.11 if missing;
#   2. pip install requirements.txt and requirements-ros.txt (skipped when a
#      stamp holding the hash of both files and the interpreter is unchanged);
#   3. build this repo's ROS package (msg/srv/action + our Python package) with
#      plain cmake and install it into the venv prefix (skipped when nothing
#      that goes into the build changed since the last install).
# Env: PYTHON (interpreter for the venv, default python3.11), VENV (default
# <repo>/.venv), MARCH_FORCE=1 to redo every step, VERBOSE=1 for full output.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
# shellcheck source=lib/python311.sh
source "$ROOT/scripts/lib/python311.sh"
VENV="${VENV:-$ROOT/.venv}"
BUILD_DIR="$ROOT/build"
LOG_DIR="$BUILD_DIR/setup-logs"
PIP_STAMP="$VENV/.stamp-requirements"
BUILD_STAMP="$VENV/.stamp-march-ros-build"
FORCE="${MARCH_FORCE:-0}"
VERBOSE="${VERBOSE:-0}"
mkdir -p "$LOG_DIR"
# Serialise concurrent runs in the same checkout (they share .venv and build/).
if command -v flock >/dev/null 2>&1; then
  exec 9>"$BUILD_DIR/.setup.lock"
  flock 9
fi

say() { printf '[setup] %s\n' "$*"; }
die() { printf '[setup] ERROR: %s\n' "$*" >&2; exit 1; }

# run <log name> <description> <cmd...>: quiet unless it fails (then the log tail).
run() {
  local name="$1" desc="$2"; shift 2
  local log="$LOG_DIR/$name.log"
  local rc=0
  if [[ "$VERBOSE" == 1 ]]; then
    "$@" 2>&1 </dev/null | tee "$log" || rc=$?
  else
    "$@" >"$log" 2>&1 </dev/null || rc=$?
  fi
  if [[ $rc -ne 0 ]]; then
    printf '[setup] ERROR: %s failed (exit %d). Last lines of %s:\n' "$desc" "$rc" "$log" >&2
    # pip warns about every missing local index dir; keep those out of the tail
    grep -v "is ignored: it is neither a file nor a directory" "$log" | tail -n 40 >&2 || true
    exit "$rc"
  fi
}

hash_files() { cat "$@" | sha256sum | cut -d' ' -f1; }

# ------------------------------------------------------------------ 1. venv
if [[ ! -x "$VENV/bin/python" ]]; then
  PY="$(find_python311)"
  [[ -n "$PY" ]] || die "no Python 3.11 found (set PYTHON=/path/to/python3.11)"
  say "creating venv $VENV with $PY"
  run venv "creating the venv" "$PY" -m venv "$VENV"
  FORCE=1
fi
VPY="$VENV/bin/python"
"$VPY" -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' 2>/dev/null ||
  die "$VENV is not a Python 3.11 venv; remove it and re-run"

# ---------------------------------------------------------- 2. pip installs
req_hash="$(hash_files requirements.txt requirements-ros.txt)-$("$VPY" -c 'import sys; print(sys.version.split()[0])')"
if [[ "$FORCE" == 1 || ! -f "$PIP_STAMP" || "$(cat "$PIP_STAMP")" != "$req_hash" ]]; then
  say "pip install -r requirements.txt -r requirements-ros.txt (log: $LOG_DIR/pip.log)"
  rm -f "$PIP_STAMP" "$BUILD_STAMP"
  run pip "pip install" "$VPY" -m pip install --no-input --disable-pip-version-check \
    -r requirements.txt -r requirements-ros.txt
  # rclpy needs the Fast DDS RMW; check it really loads (fails fast, clear message)
  run rclpy-check "importing rclpy" "$VPY" -c "import rclpy"
  echo "$req_hash" >"$PIP_STAMP"
else
  say "requirements unchanged, skipping pip"
fi

# ---------------------------------------------------- 3. build + install
# Everything that goes into the installed package.
build_inputs=(CMakeLists.txt package.xml executables.txt)
while IFS= read -r -d '' f; do build_inputs+=("$f"); done < <(
  find msg srv action config launch march_ros -type f \
    ! -name '*.pyc' ! -path '*/__pycache__/*' -print0 2>/dev/null | sort -z)
build_hash="$(hash_files "${build_inputs[@]}")-$req_hash"
if [[ "$FORCE" == 1 || ! -f "$BUILD_STAMP" || "$(cat "$BUILD_STAMP")" != "$build_hash" ]]; then
  say "building the march_ros ROS package into $VENV (log: $LOG_DIR/cmake-*.log)"
  command -v cmake >/dev/null 2>&1 || die "cmake not found (need >= 3.21)"
  command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1 || die "no C compiler found"
  # A build dir configured for another prefix/interpreter would be reused wrongly.
  if [[ -f "$BUILD_DIR/CMakeCache.txt" ]] &&
     ! grep -qx "CMAKE_INSTALL_PREFIX:PATH=$VENV" "$BUILD_DIR/CMakeCache.txt"; then
    find "$BUILD_DIR" -mindepth 1 -maxdepth 1 ! -name setup-logs -exec rm -rf {} +
  fi
  export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
  export VIRTUAL_ENV="$VENV"
  export PATH="$VENV/bin:$PATH"
  run cmake-configure "cmake configure" cmake -S . -B "$BUILD_DIR" \
    -DCMAKE_INSTALL_PREFIX="$VENV" -DBUILD_TESTING=OFF \
    -DPython3_EXECUTABLE="$VPY" -DPython3_FIND_VIRTUALENV=ONLY
  run cmake-build "cmake build" cmake --build "$BUILD_DIR" -j2
  run cmake-install "cmake install" cmake --install "$BUILD_DIR"
  # Check the installed interfaces import from outside the source tree.
  run import-check "importing the installed interfaces" \
    env -u PYTHONPATH -C / "$VPY" -c \
    "import march_ros.msg, march_ros.srv, march_ros.action; from march_ros.msg import ValueGrid; ValueGrid()"
  echo "$build_hash" >"$BUILD_STAMP"
else
  say "march_ros package up to date, skipping cmake"
fi
# ------------------------------------------- 4. compile the numba kernels
# Into their on-disk caches, for the installed copy (what `march` and `ros2 run` use) and the source
# tree (what the tests import), so the first run does not wait about 40 s for the compiler. A numba
# cache is invalidated by a change of its source file; the build hash above covers every file of march_ros/.
KERNEL_STAMP="$VENV/.stamp-kernels"
kernel_hash="$build_hash"
if [[ "$FORCE" == 1 || ! -f "$KERNEL_STAMP" || "$(cat "$KERNEL_STAMP")" != "$kernel_hash" ]]; then
  say "compiling the numba kernels (installed copy and source tree; log: $LOG_DIR/kernels-*.log)"
  run kernels-installed "compiling the installed copy's kernels" "$VPY" scripts/compile_kernels.py --installed
  run kernels-source "compiling the source tree's kernels" "$VPY" scripts/compile_kernels.py
  echo "$kernel_hash" >"$KERNEL_STAMP"
else
  say "numba kernels up to date, skipping"
fi
say "ok ($VENV)"
