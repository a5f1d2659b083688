#!/usr/bin/env bash
# Try a notebook as a new user would: JupyterLab headless on 127.0.0.1, the notebook opened in
# headless Chromium, Run All Cells, the trame 3D view rendered, a slider moved, screenshots.
#
#   tools/browser_trial.sh [--overlay] [--no-comm-subshells] [--backend=NAME] [NOTEBOOK ...]
#   (NOTEBOOK: a file in notebooks/; default: all of them, one after the other, in one
#   JupyterLab; each notebook's kernel is shut down before the next one starts)
# Prints one summary line per notebook (cells run, view painted, slider moved and view redrawn,
# console errors) and writes them to out/browser/.../summary.txt.
#
# Needs /usr/bin/chromium (apt-get install -y chromium) and node/npm; playwright-core is
# npm-installed into tools/browser/ on first use (it never downloads a browser).
# --overlay  first installs, into out/browser/pydeps (NOT the project venv), the pieces that
#            pyvista >= 0.49's trame backend needs and the venv lacks (trame-pyvista and its
#            jupyter extras), and puts them on the kernel's PYTHONPATH / JUPYTER_PATH.
# --no-comm-subshells  sets JupyterLab's commsOverSubshells to "disabled" in the fresh settings
#            folder (see the note where it is written).
# --backend=NAME  sets CURVELAB_NOTEBOOK_BACKEND (pyvista's trame modes: trame, server, client);
#            unset, the notebook's viz.setup_notebook() picks its default, as a new user gets.
# Writes out/browser/{venv,overlay}[-BACKEND][-nosubshells]/<stem>_*.png, <stem>_trial.log,
# <stem>_trial.json, <stem>_summary.txt, summary.txt, jupyter.log.
# Exit status: 0 every check passed, 1 a check failed, 2 set-up failed.
# Every process it starts (JupyterLab, its kernels, node, Chromium) is stopped by its id at exit.
set -u
ROOT=$(cd "$(dirname "$0")/.." && pwd)
cd "$ROOT"
OUT="$ROOT/out/browser"
OVERLAY=0
BACKEND=""
NOSUB=0
NBS=()
for a in "$@"; do
  case "$a" in
    --overlay) OVERLAY=1 ;;
    --backend=*) BACKEND=${a#--backend=} ;;
    --no-comm-subshells) NOSUB=1 ;;
    -h|--help) sed -n 2,22p "$0"; exit 0 ;;
    *) NBS+=("$(basename "$a")") ;;
  esac
done
die() { echo "browser_trial: $*" >&2; exit 2; }

[ -x /usr/bin/chromium ] || die "/usr/bin/chromium not found: run 'apt-get install -y chromium' (Debian package)"
command -v node >/dev/null || die "node not found"
[ -x .venv/bin/jupyter ] || die ".venv/bin/jupyter not found: run 'make setup'"
if [ ${#NBS[@]} -eq 0 ]; then
  for f in notebooks/*.ipynb; do NBS+=("$(basename "$f")"); done
fi
for NB in "${NBS[@]}"; do [ -f "notebooks/$NB" ] || die "notebooks/$NB not found"; done
[ "$OVERLAY" = 1 ] && OUT="$OUT/overlay" || OUT="$OUT/venv"
[ -n "$BACKEND" ] && OUT="$OUT-$BACKEND"
[ "$NOSUB" = 1 ] && OUT="$OUT-nosubshells"
mkdir -p "$OUT"

if [ ! -f tools/browser/node_modules/playwright-core/index.mjs ]; then
  (cd tools/browser && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 timeout 300 npm install) \
    || die "npm install in tools/browser failed"
fi

PYDEPS="$ROOT/out/browser/pydeps"
if [ "$OVERLAY" = 1 ]; then
  if [ ! -f "$PYDEPS/.done" ]; then
    # versions pinned to what trame-pyvista 0.3.6 accepts beside the venv's trame 4.0 stack
    timeout 300 .venv/bin/python -m pip install -q --no-deps --target "$PYDEPS" \
      "trame-pyvista==0.3.6" "trame-dataclass>=2.2.1,<2.2.3" "trame-rca>=2.11.6,<2.11.9" \
      "trame-vtklocal>=1.7.1,<1.8.2" "anywidget>=0.9" psygnal loguru \
      || die "pip install --target $PYDEPS failed"
    # pip --target cannot merge into the venv's regular package trame.app: extend its __path__
    cat > "$PYDEPS/sitecustomize.py" <<'EOF'
import importlib.util
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))


class _ExtendTrameApp:
    def find_spec(self, name, path=None, target=None):
        if name != "trame.app":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations is not None:
            spec.submodule_search_locations.append(os.path.join(_HERE, "trame", "app"))
        return spec


sys.meta_path.insert(0, _ExtendTrameApp())
EOF
    touch "$PYDEPS/.done"
  fi
  export PYTHONPATH="$PYDEPS${PYTHONPATH:+:$PYTHONPATH}"
  export JUPYTER_PATH="$PYDEPS/share/jupyter${JUPYTER_PATH:+:$JUPYTER_PATH}"
fi

# a fresh Jupyter home, as a new user has; the trame backend (not the tests' static one)
JHOME=$(mktemp -d /tmp/curvelab-jupyter-XXXXXX)
export JUPYTER_CONFIG_DIR="$JHOME/config" JUPYTER_RUNTIME_DIR="$JHOME/runtime" \
  JUPYTERLAB_SETTINGS_DIR="$JHOME/lab-settings" JUPYTERLAB_WORKSPACES_DIR="$JHOME/lab-workspaces" \
  IPYTHONDIR="$JHOME/ipython"
# no autosave: the trial runs the committed notebooks in place (their relative data paths) and
# must not write their outputs back into notebooks/
mkdir -p "$JUPYTERLAB_SETTINGS_DIR/@jupyterlab/docmanager-extension"
echo '{"autosave": false}' \
  >"$JUPYTERLAB_SETTINGS_DIR/@jupyterlab/docmanager-extension/plugin.jupyterlab-settings"
# every cell in the page (no windowing): the trial reads each cell's prompt to know it ran
mkdir -p "$JUPYTERLAB_SETTINGS_DIR/@jupyterlab/notebook-extension"
echo '{"windowingMode": "none"}' \
  >"$JUPYTERLAB_SETTINGS_DIR/@jupyterlab/notebook-extension/tracker.jupyterlab-settings"
if [ "$NOSUB" = 1 ]; then
  # JupyterLab >= 4.4 sends widget (comm) messages to a kernel subshell, a second thread in
  # ipykernel >= 7: the slider's callback then renders VTK off the thread that owns its OpenGL
  # context. This user setting keeps comm messages on the main shell.
  mkdir -p "$JUPYTERLAB_SETTINGS_DIR/@jupyterlab/apputils-extension"
  echo '{"commsOverSubshells": "disabled"}' \
    >"$JUPYTERLAB_SETTINGS_DIR/@jupyterlab/apputils-extension/kernels-settings.jupyterlab-settings"
fi
unset CURVELAB_NOTEBOOK_BACKEND MPLBACKEND DISPLAY
[ -n "$BACKEND" ] && export CURVELAB_NOTEBOOK_BACKEND="$BACKEND"
export PATH="$ROOT/.venv/bin:$PATH"
.venv/bin/python -c "import trame_pyvista" 2>/dev/null \
  && echo "browser_trial: trame_pyvista importable" \
  || echo "browser_trial: WARNING trame_pyvista not importable: curvelab.viz.setup_notebook() will fall back to 'static'"

PORT=$(.venv/bin/python -c "import socket; s=socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1])")
JPID=""
NPID=""
descendants() { # pid -> its descendants' pids (a bounded walk of /proc)
  local todo=("$1") out=() p c n=0
  while [ ${#todo[@]} -gt 0 ] && [ $n -lt 500 ]; do
    p=${todo[0]}; todo=("${todo[@]:1}"); n=$((n + 1))
    for c in $(ps -o pid= --ppid "$p" 2>/dev/null); do out+=("$c"); todo+=("$c"); done
  done
  echo "${out[@]:-}"
}
cleanup() {
  local pids=""
  [ -n "$NPID" ] && kill -- "-$NPID" 2>/dev/null  # the node + Chromium process group
  [ -n "$JPID" ] && pids="$pids $JPID $(descendants "$JPID")"
  # SIGTERM: the server shuts its kernels down (they run in sessions of their own)
  if [ -n "$JPID" ]; then
    kill "$JPID" 2>/dev/null
    for _ in $(seq 30); do kill -0 "$JPID" 2>/dev/null || break; sleep 0.5; done
  fi
  for p in $pids; do kill "$p" 2>/dev/null; done
  sleep 1
  for p in $pids; do kill -9 "$p" 2>/dev/null; done
  rm -rf "$JHOME"
}
trap cleanup EXIT
trap 'exit 1' INT TERM

ROOTFLAG=""
[ "$(id -u)" = 0 ] && ROOTFLAG=--allow-root  # this workplace runs as root
.venv/bin/jupyter lab --no-browser $ROOTFLAG --IdentityProvider.token='' --ServerApp.password='' --ServerApp.disable_check_xsrf=True \
  --ServerApp.ip=127.0.0.1 --port="$PORT" --ServerApp.port_retries=0 \
  --notebook-dir="$ROOT/notebooks" --LabApp.news_url=None \
  --LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate --LabApp.extension_manager=readonly \
  >"$OUT/jupyter.log" 2>&1 &
JPID=$!
up=0
for _ in $(seq 120); do
  if curl -s -o /dev/null -w '%{http_code}' "http://127.0.0.1:$PORT/api/status" 2>/dev/null | grep -q 200; then up=1; break; fi
  kill -0 "$JPID" 2>/dev/null || break
  sleep 0.5
done
[ "$up" = 1 ] || { tail -20 "$OUT/jupyter.log" >&2; die "JupyterLab did not answer on 127.0.0.1:$PORT in 60 s"; }
echo "browser_trial: JupyterLab up on http://127.0.0.1:$PORT (pid $JPID)"

# (the server runs with disable_check_xsrf on 127.0.0.1 only, so these DELETEs are accepted)
stop_kernels() { # shut down every session's kernel through the server's REST API
  local ids
  ids=$(curl -s "http://127.0.0.1:$PORT/api/sessions" | .venv/bin/python -c \
    "import json, sys; print(' '.join(s['id'] for s in json.load(sys.stdin)))" 2>/dev/null)
  for id in $ids; do curl -s -X DELETE "http://127.0.0.1:$PORT/api/sessions/$id" >/dev/null; done
}

rc=0
: >"$OUT/summary.txt"
for NB in "${NBS[@]}"; do
  stem=${NB%.ipynb}
  rm -f "$OUT/${stem}"_*.png "$OUT/${stem}_summary.txt"
  echo "browser_trial: === $NB"
  # its own process group, so Chromium goes with it even if node is killed on the time-out
  setsid timeout -k 10 720 node tools/browser_trial.mjs --url "http://127.0.0.1:$PORT" \
    --notebook "$NB" --out "$OUT" --run-timeout "${BROWSER_TRIAL_RUN_TIMEOUT:-420}" &
  NPID=$!
  wait "$NPID"
  nrc=$?
  NPID=""
  [ "$nrc" = 0 ] || rc=1
  if [ -f "$OUT/${stem}_summary.txt" ]; then
    cat "$OUT/${stem}_summary.txt" >>"$OUT/summary.txt"
  else
    echo "FAIL $stem: the trial stopped before writing its summary (exit $nrc)" >>"$OUT/summary.txt"
  fi
  stop_kernels
done
nerr=$(grep -c "handleless buffer" "$OUT/jupyter.log" 2>/dev/null)
[ "${nerr:-0}" -gt 0 ] && echo "browser_trial: kernel log has ${nerr} VTK OpenGL errors ('handleless buffer': rendering off the GL context's thread?)"
echo "browser_trial: screenshots and logs in $OUT"
echo "browser_trial: summary (${#NBS[@]} notebooks):"
cat "$OUT/summary.txt"
exit $rc
