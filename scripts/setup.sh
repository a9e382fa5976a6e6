#!/usr/bin/env bash
# Set up wamkit on a fresh Debian machine: system packages for offscreen MuJoCo rendering,
# a Python 3.12 virtual environment with the pinned dependencies, and wamkit (+ the plugins
# in plugins/ and the test plugin) installed editable from this checkout.
#
# The venv lives outside the checkout, keyed by a hash of its inputs, so a new clone (or a
# CI run) on the same machine reuses it instead of downloading ~2 GB again:
#   ${WAMKIT_VENV_ROOT:-$HOME/.cache/wamkit}/venv-<hash>   and   ./.venv -> that folder
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)

log() { printf '[setup] %s\n' "$*" >&2; }

# 1. System packages (EGL/Mesa for offscreen rendering; FFmpeg libs for video decoding).
APT_PKGS="libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libosmesa6"
missing=""
for p in $APT_PKGS; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    log "installing system packages:$missing"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
  else
    log "warning: missing system packages:$missing (need root to apt-get install them)"
  fi
fi

# 2. Python 3.12.
PY=""
for cand in "${WAMKIT_PYTHON:-}" python3.12 /root/.pyenv/versions/3.12*/bin/python3.12 /usr/bin/python3.12 /usr/local/bin/python3.12; do
  [ -n "$cand" ] || continue
  if "$cand" -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then PY=$cand; break; fi
done
if [ -z "$PY" ]; then
  log "no working python3.12 found; set WAMKIT_PYTHON=/path/to/python3.12"; exit 1
fi

# 3. The venv, reused while its inputs are unchanged.
HASH=$( (cat requirements.lock; "$PY" -V) | sha256sum | cut -c1-12)
VROOT=${WAMKIT_VENV_ROOT:-$HOME/.cache/wamkit}
VENV=$VROOT/venv-$HASH
if [ ! -f "$VENV/.complete" ]; then
  log "creating $VENV with $PY (first run on this machine downloads ~2.5 GB)"
  rm -rf "$VENV"; mkdir -p "$VROOT"
  "$PY" -m venv "$VENV"
  # pip's own output goes to a log (this image's pip.conf adds noisy find-links warnings)
  if ! { "$VENV/bin/pip" install -q --upgrade pip && "$VENV/bin/pip" install -q -r requirements.lock; } >"$VROOT/install-$HASH.log" 2>&1; then
    grep -v "WARNING: Location" "$VROOT/install-$HASH.log" | tail -40 >&2; exit 1
  fi
  "$VENV/bin/pip" check
  touch "$VENV/.complete"
  # older venvs (other lock files) are ~6 GB each: keep only this one
  for old in "$VROOT"/venv-*; do [ "$old" = "$VENV" ] || rm -rf "$old"; done
else
  log "reusing $VENV"
fi
ln -sfn "$VENV" .venv

# 4. This checkout, editable, with the in-tree plugins (fast: no dependency resolution).
EDITABLE=(-e "$ROOT")
for d in plugins/*/ tests/plugins/*/; do
  [ -f "$d/pyproject.toml" ] && EDITABLE+=(-e "$ROOT/$d")
done
if ! "$VENV/bin/pip" install -q --no-deps --no-build-isolation "${EDITABLE[@]}" >"$VENV/editable.log" 2>&1; then
  cat "$VENV/editable.log" >&2; exit 1
fi
log "ready: $(.venv/bin/python -c 'import wamkit, torch; print("wamkit", wamkit.__version__, "torch", torch.__version__)')"
