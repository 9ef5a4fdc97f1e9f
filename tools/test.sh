#!/usr/bin/env bash
# Set up and run the whole test suite on a fresh machine with Python 3.11.
# - the project and its test extras into .venv
# - Debian's chromium (headless browser tests of the Meshcat pages), when run as root
# - a second venv with NDI's public client ndicapi (.venv_ndi): the Aurora emulator is
#   tested against it as a real protocol peer
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
if [ ! -x .venv/bin/python ]; then "$PY" -m venv .venv; fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e ".[test]"
if ! command -v chromium >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
    || echo "warning: could not install chromium; browser tests will be skipped" >&2
fi
if [ ! -x .venv_ndi/bin/python ]; then "$PY" -m venv .venv_ndi; fi
.venv_ndi/bin/python -m pip install --quiet ndicapi \
  || echo "warning: could not install ndicapi; the NDI peer test will be skipped" >&2
export NDICAPI_PYTHON="$PWD/.venv_ndi/bin/python"
exec .venv/bin/python -m pytest -q "$@"
