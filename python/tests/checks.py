"""What the tests share, torch-free: named checks that are collected and reported together
(a test makes many small checks and reports every one that failed, not only the first), and
running a command with its output merged. tests/trace_schema.py uses the module-level
check/finish."""
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
PYTHON_DIR = os.path.dirname(HERE)            # python/: pyproject.toml, dice_torch/
SOURCE_DIR = os.path.dirname(PYTHON_DIR)      # the repository


class Checks:
    """check(ok, what) prints and records; finish() fails the test naming every failed check."""

    def __init__(self):
        self.failures = []
        self.count = 0

    def check(self, ok, what):
        self.count += 1
        print(("ok   " if ok else "FAIL ") + what, flush=True)
        if not ok:
            self.failures.append(what)
        return ok

    def finish(self):
        failures, self.failures = self.failures, []
        if failures:
            raise AssertionError(f"{len(failures)} of {self.count} check(s) failed:\n  "
                                 + "\n  ".join(failures))


def run(cmd, **kwargs):
    """(exit status, stdout and stderr merged)."""
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs)
    return r.returncode, r.stdout


def module_command(module, *args):
    """A command running one of the package's modules with this interpreter
    (`python3 -m dice_torch.convert …`)."""
    return [sys.executable, "-m", module, *[str(a) for a in args]]


# The script-style users (tests/trace_schema.py): one collector for the process, finish()
# exits with the count of failures.
_process = Checks()


def check(ok, what):
    return _process.check(ok, what)


def finish():
    if _process.failures:
        sys.exit(f"{len(_process.failures)} check(s) failed")
