#!/usr/bin/env bash
# Set everything up, lint, and run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# test/test_view.py looks at the live view in a real browser, Debian's chromium: install it
# where it is missing and this runs as root (CI), else say what to install (that test
# then fails with the same words; it is never skipped)
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1
then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "test: installing chromium for the browser test (apt-get, log in .venv)"
    if ! (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
          chromium) > .venv/chromium-install.log 2>&1; then
      tail -n 20 .venv/chromium-install.log >&2
      echo "test: installing chromium failed; test_view's browser test will fail" >&2
    fi
  else
    echo "test: chromium is not installed; the browser test needs it:" \
      "sudo apt-get install chromium" >&2
  fi
fi
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export PYTHONUNBUFFERED=1
# one BLAS thread per process: the workers already fill the cores, and OpenBLAS's
# threads spinning beside them oversubscribe a small machine
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1
.venv/bin/ruff check .
# two workers (at most four): the tests that run a stack (marker ``stack``) share one
# worker, one at a time (test/conftest.py); the rest spread over the others
.venv/bin/python -m pytest -q -p no:cacheprovider --durations=15 \
  --numprocesses=auto --maxprocesses=4 --dist loadgroup "$@"
