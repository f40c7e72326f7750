#!/bin/sh
# Runs one of python/tests/*.py with Debian's Python (the one python3-torch installs into), or
# exits 77 (CTest: skipped) when torch is not importable there. DICE_PYTHON overrides it.
# usage: python_test.sh SCRIPT DICE_BINARY SOURCE_DIR WORK_DIR
python="${DICE_PYTHON:-/usr/bin/python3}"
if ! "$python" -c 'import torch, numpy' >/dev/null 2>&1; then
  echo "SKIP: $python cannot import torch and numpy (install python3-torch python3-numpy)"
  exit 77
fi
exec "$python" "$@"
