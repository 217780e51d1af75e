# Sourced by scripts/setup.sh and scripts/setup_bench.sh.
# find_python311: print the interpreter for a new venv: $PYTHON if set, else the
# first of python3.11 / python3 on PATH that is Python 3.11; nothing if none is.
find_python311() {
  if [[ -n "${PYTHON:-}" ]]; then
    printf '%s\n' "$PYTHON"
    return
  fi
  local cand
  for cand in python3.11 python3; do
    if command -v "$cand" >/dev/null 2>&1 &&
       [[ "$("$cand" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)" == 3.11 ]]; then
      printf '%s\n' "$cand"
      return
    fi
  done
}
