#!/bin/sh
# The real-input GUI test (tests/view_input.py) under Xvfb. Exit 77 (CTest: skipped) without
# xvfb-run, xdotool or ImageMagick's import.
# usage: view_input.sh DICE_VIEW PNG_CHECK SOURCE_DIR OUT_DIR DICE
set -u
for tool in xvfb-run xdotool import; do
  if ! command -v "$tool" >/dev/null 2>&1; then
    echo "SKIP: $tool is not installed (Debian: apt-get install xvfb xauth xdotool imagemagick)"
    exit 77
  fi
done
data="${DICE_DATA:-$3/../shared/data/eth_ucy}"
[ -d "$data" ] || data=""
exec xvfb-run -a -s "-screen 0 1400x900x24" /usr/bin/python3 "$3/tests/view_input.py" "$1" "$2" "$3" "$4" "$5" $data
