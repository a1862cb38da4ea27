#!/usr/bin/env bash
# Create (once) the project's virtual environment in .venv and install fluonerf_ns into it.
# Idempotent: re-running only reinstalls when pyproject.toml changed.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${FLUONERF_VENV:-$ROOT/.venv}"
PYTHON="${PYTHON:-python3.11}"
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3
STAMP="$VENV/.fluonerf-installed"
WANT="$(sha256sum "$ROOT/pyproject.toml" | cut -d' ' -f1)"
if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
if [ "$(cat "$STAMP" 2>/dev/null || true)" != "$WANT" ]; then
  echo "[setup] installing torch, nerfstudio and fluonerf_ns into $VENV (a few minutes the first time)"
  "$VENV/bin/pip" install -q --upgrade pip
  # torch first, pinned: a bare 'torch' requirement would pull a newer build
  "$VENV/bin/pip" install -q torch==2.14.1 torchvision==0.29.1
  "$VENV/bin/pip" install -q -e "$ROOT[test]"
  echo "$WANT" > "$STAMP"
fi
# Browser tests of the web viewer need Debian's chromium and its driver.
if [ "${FLUONERF_SKIP_BROWSER:-0}" != "1" ] && [ ! -x /usr/bin/chromedriver ] && [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
  echo "[setup] installing chromium and chromium-driver (viewer browser test)"
  apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null
fi
export PATH="$VENV/bin:$PATH"
