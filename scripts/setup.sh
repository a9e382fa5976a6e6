#!/usr/bin/env bash
# Set up wamkit on a fresh Debian machine: system packages for offscreen MuJoCo rendering,
# the pinned dependencies in a Python 3.12 venv, and wamkit (+ the plugins in plugins/ and
# the test plugin) installed editable from this checkout into ./.venv.
#
# The dependency venv lives outside the checkout, keyed by a hash of requirements.lock and
# the Python version, so a new clone (or a CI run) on the same machine reuses it instead of
# downloading ~2.5 GB again: ${WAMKIT_VENV_ROOT:-$HOME/.cache/wamkit}/deps-<hash>.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)

log() { printf '[setup] %s\n' "$*" >&2; }

# 1. System packages: EGL/Mesa for offscreen MuJoCo rendering; FFmpeg 5 shared libraries so
#    torchcodec (lerobot's fast video decoder) loads instead of falling back to pyav; Chromium
#    (headless, without its recommends) for the test that opens `wamkit report` pages.
APT_PKGS="libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libosmesa6 libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4"
BROWSER_PKGS="chromium"
missing="" browser=""
for p in $APT_PKGS; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
for p in $BROWSER_PKGS; do dpkg -s "$p" >/dev/null 2>&1 || browser="$browser $p"; done
if [ -n "$missing$browser" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    log "installing system packages:$missing$browser"
    apt-get update -qq || log "warning: apt-get update failed; installing from the package lists already here"
    [ -z "$missing" ] || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
    # only tests/test_report.py needs the browser: its absence never stops the set-up
    [ -z "$browser" ] || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $browser >/dev/null \
      || log "warning: could not install$browser (tests/test_report.py needs it)"
  else
    log "warning: missing system packages:$missing$browser (need root to apt-get install them)"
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

# 3. The dependencies: one shared venv per lock file, reused while its inputs are unchanged.
HASH=$( (cat requirements.lock; "$PY" -V) | sha256sum | cut -c1-12)
VROOT=${WAMKIT_VENV_ROOT:-$HOME/.cache/wamkit}
DEPS=$VROOT/deps-$HASH
if [ ! -f "$DEPS/.complete" ]; then
  rm -rf "$DEPS"; mkdir -p "$VROOT"
  # A lock change starts from a copy of the last complete venv of the same Python, so only the
  # packages that changed download (a fresh machine, or a new Python, builds from scratch).
  SEED=""
  for old in $(ls -dt "$VROOT"/deps-* 2>/dev/null); do  # newest first; links are other names of a venv
    if [ ! -L "$old" ] && [ -f "$old/.complete" ] && [ "$("$old/bin/python" -V 2>&1)" = "$("$PY" -V 2>&1)" ]; then
      SEED=$old; break
    fi
  done
  if [ -n "$SEED" ]; then
    log "updating a copy of $SEED to the new lock in $DEPS"
    mkdir -p "$DEPS" && cp -a "$SEED/." "$DEPS/" && rm -f "$DEPS/.complete"
    # the venv's scripts name its own path (shebangs, activate): point them at the copy
    { grep -rlI -- "${SEED##*/}" "$DEPS/bin" "$DEPS/pyvenv.cfg" || true; } | xargs -r sed -i "s|${SEED##*/}|${DEPS##*/}|g"
  else
    log "creating $DEPS with $PY (the first run on a machine downloads ~2.5 GB)"
    "$PY" -m venv "$DEPS"
  fi
  # pip's own output goes to a log (this image's pip.conf adds noisy find-links warnings)
  # gym-pusht pulls in opencv-python (GUI build) next to opencv-python-headless, both writing cv2/:
  # the headless build is installed again last, so its files are the ones on disk whatever pip's order
  HEADLESS=$(grep '^opencv-python-headless==' requirements.lock || true)
  if ! { "$DEPS/bin/python" -m pip install -q --upgrade pip && "$DEPS/bin/python" -m pip install -q -r requirements.lock &&
         { [ -z "$HEADLESS" ] || "$DEPS/bin/python" -m pip install -q --no-deps --force-reinstall "$HEADLESS"; }; } \
       >"$VROOT/install-$HASH.log" 2>&1; then
    grep -v "WARNING: Location" "$VROOT/install-$HASH.log" | tail -40 >&2; exit 1
  fi
  # what the lock no longer names leaves (names compared as pip normalises them)
  norm() { grep -v '^#' | cut -d= -f1 | tr 'A-Z_.' 'a-z--' | sort -u; }
  stale=$(comm -23 <("$DEPS/bin/python" -m pip freeze --exclude-editable 2>/dev/null | norm) \
                   <(norm < requirements.lock) | grep -vx 'pip\|setuptools\|wheel' || true)
  if [ -n "$stale" ]; then
    log "removing packages the lock no longer names: $(echo $stale)"
    if ! "$DEPS/bin/python" -m pip uninstall -q -y $stale >>"$VROOT/install-$HASH.log" 2>&1; then
      tail -20 "$VROOT/install-$HASH.log" >&2; exit 1
    fi
  fi
  "$DEPS/bin/python" -m pip check
  touch "$DEPS/.complete"
  # dependency venvs of other lock files are ~6 GB each: keep this one, the newest other (a job
  # still running may use it) and every one a live checkout's .venv names (each checkout records
  # itself in $VROOT/users; a checkout that is gone is forgotten); links to removed venvs go too
  used=$(for u in "$VROOT"/users/*; do
           [ -f "$u" ] || continue
           pth="$(cat "$u")/.venv/lib/python3.12/site-packages/_wamkit_deps.pth"
           if [ -f "$pth" ]; then  # the venv it names, as a real path (a deps-* link and its target alike)
             { sed -n "s|.*addsitedir('\(.*\)/lib/python3.12/site-packages').*|\1|p" "$pth"
               grep -o "[^'\" ]*/deps-[0-9a-f]*" "$pth"; } | while read -r d; do readlink -f "$d"; done
           else rm -f "$u"; fi
         done | sort -u)
  keep=$( { ls -dt "$VROOT"/deps-* 2>/dev/null || true; } | while read -r d; do
            [ -L "$d" ] || [ "$d" = "$DEPS" ] || echo "$d"; done | head -1 || true)
  for old in "$VROOT"/deps-* "$VROOT"/venv-* "$VROOT"/install-*.log; do
    [ -e "$old" ] || [ -L "$old" ] || continue
    case "$old" in "$DEPS"|"$keep"|"$VROOT/install-$HASH.log") continue ;; esac
    printf '%s\n' "$used" | grep -qxF "$(readlink -f "$old")" && continue
    if [ -L "$old" ] && [ -e "$old" ]; then  # a link to a kept venv stays (jobs may run under its name)
      target=$(readlink -f "$old")
      [ "$target" = "$(readlink -f "$DEPS")" ] && continue
      [ -n "$keep" ] && [ "$target" = "$(readlink -f "$keep")" ] && continue
    fi
    rm -rf "$old"
  done
else
  log "reusing $DEPS"
fi

# 4. This checkout's own light venv (.venv) that sees the shared dependencies through a .pth
#    file, with wamkit and the in-tree plugins installed editable into it. Each checkout has
#    its own, so two clones never point one venv at each other's sources.
SITE=.venv/lib/python3.12/site-packages
LINK="import site; site.addsitedir('$DEPS/lib/python3.12/site-packages')"
if [ -L .venv ] || [ ! -x .venv/bin/python ] || [ "$(cat "$SITE/_wamkit_deps.pth" 2>/dev/null)" != "$LINK" ]; then
  rm -rf .venv
  "$PY" -m venv --without-pip .venv
  echo "$LINK" > "$SITE/_wamkit_deps.pth"
fi
mkdir -p "$VROOT/users" && echo "$ROOT" > "$VROOT/users/$(echo "$ROOT" | sha256sum | cut -c1-16)"
EDITABLE=(-e "$ROOT")
for d in plugins/*/ tests/plugins/*/; do
  [ -f "$d/pyproject.toml" ] && EDITABLE+=(-e "$ROOT/$d")
done
if ! .venv/bin/python -m pip install -q --no-deps --no-build-isolation "${EDITABLE[@]}" >.venv/editable.log 2>&1; then
  cat .venv/editable.log >&2; exit 1
fi
# lerobot's executables (lerobot-eval, lerobot-train, lerobot-record, ...) on .venv/bin, run by
# this checkout's interpreter so lerobot discovers the in-tree plugins (lerobot_policy_wamkit, ...)
for exe in "$DEPS"/bin/lerobot-*; do
  [ -f "$exe" ] || continue
  { echo "#!$ROOT/.venv/bin/python"; tail -n +2 "$exe"; } > ".venv/bin/${exe##*/}"
  chmod +x ".venv/bin/${exe##*/}"
done
log "ready: $(.venv/bin/python -c 'import wamkit, torch; print("wamkit", wamkit.__version__, "torch", torch.__version__)')"
