"""Fixtures of the dice_torch tests: the dice binary, the repository, work folders, the ETH/UCY
data and a collector of named checks.

- dice_torch: the installed package (`pip install -e python`, docs/pytorch.md "Install") when
  there is one; else, run from a checkout without it, python/ goes first on sys.path and on
  PYTHONPATH (so the commands the tests start, `python3 -m dice_torch.convert …`, import it
  too). The header of the run says which.
- the dice binary: $DICE_BIN, else <repository>/build/app/dice; the tests that need it are
  skipped, saying how to build it, when it is not there.
- ETH/UCY: $DICE_DATA, else <repository>/../shared/data/eth_ucy; the tests that need it are
  skipped, saying so, when neither holds the data.
"""
import importlib.metadata
import importlib.util
import os
import sys

import pytest

from checks import PYTHON_DIR, SOURCE_DIR, Checks

try:
    _INSTALLED = importlib.metadata.distribution("dice-torch")
except importlib.metadata.PackageNotFoundError:
    _INSTALLED = None
if _INSTALLED is None:
    sys.path.insert(0, PYTHON_DIR)
    os.environ["PYTHONPATH"] = os.pathsep.join(
        p for p in (PYTHON_DIR, os.environ.get("PYTHONPATH")) if p)

BUILD_HINT = ("build it as the README says (cmake -S . -B build -G Ninja "
              "-DCMAKE_BUILD_TYPE=Release && cmake --build build) or set DICE_BIN")


def pytest_report_header(config):
    spec = importlib.util.find_spec("dice_torch")
    where = spec.origin if spec else "not importable"
    how = (f"installed ({_INSTALLED.metadata['Name']} {_INSTALLED.version})" if _INSTALLED
           else "not installed: python/ put on sys.path and PYTHONPATH")
    return [f"dice_torch: {where}, {how}",
            f"dice binary: {dice_path()}" + ("" if _executable(dice_path()) else " (missing)"),
            f"ETH/UCY: {find_data() or 'not found'}"]


def dice_path():
    bin = os.environ.get("DICE_BIN")
    return os.path.abspath(bin) if bin else os.path.join(SOURCE_DIR, "build", "app", "dice")


def _executable(path):
    return os.path.isfile(path) and os.access(path, os.X_OK)


def find_data():
    for candidate in (os.environ.get("DICE_DATA", ""),
                      os.path.join(SOURCE_DIR, "..", "shared", "data", "eth_ucy")):
        if candidate and os.path.isdir(os.path.join(candidate, "all_data")):
            return os.path.abspath(candidate)
    return None


@pytest.fixture(scope="module")
def dice():
    """The dice binary; the test is skipped where it is not built."""
    path = dice_path()
    if not _executable(path):
        pytest.skip(f"no dice binary at {path}: {BUILD_HINT}")
    return path


@pytest.fixture(scope="module")
def source_dir():
    """The repository (assets/, docs/, python/)."""
    return SOURCE_DIR


@pytest.fixture(scope="module")
def eth_data():
    """The ETH/UCY directory; the test is skipped where there is none."""
    root = find_data()
    if root is None:
        pytest.skip("no ETH/UCY data: set DICE_DATA to its directory (all_data/, train/, val/) "
                    "or put it at ../shared/data/eth_ucy next to the checkout (README, \"Data\")")
    return root


@pytest.fixture(scope="module")
def work(request, tmp_path_factory):
    """A folder for the files of one test module (under pytest's --basetemp)."""
    name = request.module.__name__.rsplit(".", 1)[-1].removeprefix("test_")
    return str(tmp_path_factory.mktemp(name))


@pytest.fixture
def checks():
    """Named checks: checks.check(ok, what) for each, checks.finish() at the end fails the test
    with every failed one (and fails it anyway if finish was not reached)."""
    collector = Checks()
    yield collector
    if collector.failures:
        collector.finish()


def pytest_configure(config):
    """One torch thread per test process (CTest runs two test files at a time on two cores)."""
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)
