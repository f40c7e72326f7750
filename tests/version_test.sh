#!/bin/sh
# dice --version, dice-view --version and the Python package (dice_torch.__version__, which
# python/pyproject.toml reads) name one release: CMake's project(VERSION), given as EXPECTED.
# usage: version_test.sh EXPECTED DICE_BINARY DICE_VIEW_BINARY SOURCE_DIR
expected="$1"; dice="$2"; view="$3"; source="$4"
status=0
check() {
  if [ "$2" = "$3" ]; then echo "ok   $1: $2"; else echo "FAIL $1: '$2', expected '$3'"; status=1; fi
}
check "dice --version" "$("$dice" --version)" "dice $expected"
check "dice-view --version" "$("$view" --version)" "dice-view $expected"
python_version=$(sed -n 's/^__version__ = "\(.*\)"$/\1/p' "$source/python/dice_torch/__init__.py")
check "dice_torch.__version__" "$python_version" "$expected"
exit $status
