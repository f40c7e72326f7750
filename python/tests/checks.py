"""What the check-style test scripts share: a named check that records failures, and running a
command with its output merged."""
import subprocess
import sys

failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)


def run(cmd):
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return r.returncode, r.stdout


def finish():
    if failures:
        sys.exit(f"{len(failures)} check(s) failed")
