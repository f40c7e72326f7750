#!/bin/sh
# Runs one file of python/tests/ under pytest with Debian's Python (the one python3-torch
# installs into; DICE_PYTHON overrides it), with DICE_BIN set to the dice binary and pytest's
# temporary folders and report under WORK_DIR (no cache written anywhere). Exit status: pytest's,
# but 77 (CTest: skipped) where that Python cannot import torch, numpy and pytest, or where every
# test in the file was skipped (pytest says 0); a file that collects no test (pytest's 5) fails.
# usage: python_test.sh TEST_FILE DICE_BINARY WORK_DIR
test_file="$1"; dice="$2"; work="$3"
python="${DICE_PYTHON:-/usr/bin/python3}"
if ! "$python" -c 'import torch, numpy, pytest' >/dev/null 2>&1; then
  echo "SKIP: $python cannot import torch, numpy and pytest" \
       "(install python3-torch python3-numpy python3-pytest: scripts/setup.sh)"
  exit 77
fi
mkdir -p "$work"
rm -f "$work/report.xml"
DICE_BIN="$dice" "$python" -m pytest -v -rs -p no:cacheprovider --basetemp "$work/tmp" \
  --junitxml "$work/report.xml" "$test_file"
status=$?
if [ "$status" -eq 5 ]; then
  echo "FAIL: pytest collected no tests from $test_file"
  exit 1
fi
if [ "$status" -eq 0 ] && "$python" - "$work/report.xml" <<'PY'
import sys
import xml.etree.ElementTree as ET
suite = ET.parse(sys.argv[1]).getroot()
suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
tests, skipped = int(suite.get("tests")), int(suite.get("skipped"))
sys.exit(0 if tests > 0 and skipped == tests else 1)
PY
then
  echo "SKIP: every test in $test_file was skipped (the reasons above)"
  exit 77
fi
exit "$status"
