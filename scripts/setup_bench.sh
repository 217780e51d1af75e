#!/usr/bin/env bash
# Set up the benchmark venv .venv-bench (Python 3.11) with requirements.txt +
# requirements-bench.txt (hj_reachability + CPU jax), idempotently and without
# prompts. Separate from .venv: jax is a benchmark extra, never a dependency,
# and `make test` does not use it. Skips pip when a stamp holding the hash of
# both files and the interpreter version is unchanged.
# Env: PYTHON (interpreter, default python3.11), BENCH_VENV (default <repo>/.venv-bench).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
# shellcheck source=lib/python311.sh
source "$ROOT/scripts/lib/python311.sh"
VENV="${BENCH_VENV:-$ROOT/.venv-bench}"
STAMP="$VENV/.stamp-requirements-bench"
say() { printf '[setup-bench] %s\n' "$*"; }
die() { printf '[setup-bench] ERROR: %s\n' "$*" >&2; exit 1; }

if [[ ! -x "$VENV/bin/python" ]]; then
  PY="$(find_python311)"
  [[ -n "$PY" ]] || die "no Python 3.11 found (set PYTHON=/path/to/python3.11)"
  say "creating $VENV with $PY"
  "$PY" -m venv "$VENV" </dev/null
fi
VPY="$VENV/bin/python"
"$VPY" -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' 2>/dev/null ||
  die "$VENV is not a Python 3.11 venv; remove it and re-run"

want="$(cat requirements.txt requirements-bench.txt | sha256sum | cut -d' ' -f1)-$("$VPY" -c 'import sys; print(sys.version.split()[0])')"
if [[ ! -f "$STAMP" || "$(cat "$STAMP")" != "$want" ]]; then
  say "pip install -r requirements.txt -r requirements-bench.txt"
  rm -f "$STAMP"
  "$VPY" -m pip install --no-input --disable-pip-version-check -q \
    -r requirements.txt -r requirements-bench.txt </dev/null
  "$VPY" -c 'import jax, hj_reachability' || die "jax / hj_reachability do not import in $VENV"
  echo "$want" > "$STAMP"
else
  say "$VENV up to date"
fi
