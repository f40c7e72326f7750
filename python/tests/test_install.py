"""python/ installs as docs/pytorch.md "Install" says, and names dice's release (CTest:
python_install).

- `python3 -m venv --system-site-packages` + `pip install --no-build-isolation --no-index -e
  python` in a new venv, offline: no package index, no pip configuration file, no PIP_*
  settings, no cache; there `import dice_torch` loads the checkout's python/dice_torch/ through
  the install, `__version__` is the installed version, the console scripts and `python -m
  dice_torch.convert / train` run, and python/ holds nothing new afterwards (no *.egg-info, no
  build/);
- dice_torch.__version__ is what pyproject.toml's version reads, and the release of
  `dice --version`.
Skipped where the venv module cannot make a venv with pip (Debian: python3-venv) or setuptools
and wheel are missing (python3-setuptools, python3-wheel): scripts/setup.sh installs them.
"""
import importlib.metadata
import importlib.util
import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("torch")

from checks import PYTHON_DIR, SOURCE_DIR, run  # noqa: E402

import dice_torch  # noqa: E402

SETUP_HINT = "scripts/setup.sh installs python3-venv, python3-setuptools and python3-wheel"


def offline_env():
    """The environment of a machine with no pip configuration: nothing from PIP_* or a config
    file (this one may name a package index or a folder of wheels), no PYTHONPATH (the package
    must come from the install)."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("PIP_") and k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(PIP_CONFIG_FILE=os.devnull, PIP_NO_CACHE_DIR="1",
               PIP_DISABLE_PIP_VERSION_CHECK="1", PIP_NO_INPUT="1")
    return env


def python_entries():
    """What python/ holds (names), but caches and what git ignores anyway."""
    return sorted(n for n in os.listdir(PYTHON_DIR) if n != "__pycache__")


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    """A venv made and installed into with the commands of docs/pytorch.md "Install"."""
    for module, package in (("ensurepip", "python3-venv"), ("venv", "python3-venv"),
                            ("setuptools", "python3-setuptools"), ("wheel", "python3-wheel")):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{sys.executable} cannot import {module} (Debian: {package}); "
                        f"{SETUP_HINT}")
    root = tmp_path_factory.mktemp("install")
    path = str(root / ".venv")
    env = offline_env()
    before = python_entries()
    code, out = run([sys.executable, "-m", "venv", "--system-site-packages", path], env=env,
                    cwd=SOURCE_DIR, timeout=240)
    if code != 0 and "ensurepip" in out:
        pytest.skip(f"python3 -m venv cannot install pip into a venv here ({out.strip()[-200:]}); "
                    f"{SETUP_HINT}")
    assert code == 0, f"python3 -m venv --system-site-packages: {out}"
    pip = os.path.join(path, "bin", "pip")
    code, out = run([pip, "install", "--no-build-isolation", "--no-index", "-e", "python"],
                    env=env, cwd=SOURCE_DIR, timeout=240)
    print(out)
    assert code == 0, f"pip install --no-build-isolation --no-index -e python: {out}"
    return {"path": path, "python": os.path.join(path, "bin", "python"), "env": env,
            "root": str(root), "install_log": out, "before": before}


def test_editable_install_into_a_system_site_packages_venv_works_offline(venv):
    out = venv["install_log"]
    assert "Successfully installed dice-torch-" in out, out


def test_venv_imports_the_installed_package_from_the_checkout(venv):
    probe = ("import importlib.metadata, json, dice_torch, torch, numpy\n"
             "print(json.dumps({'version': dice_torch.__version__, 'file': dice_torch.__file__,"
             " 'installed': importlib.metadata.version('dice-torch'),"
             " 'torch': torch.__file__}))")
    # From the venv's folder: neither the checkout nor python/ is on sys.path there.
    code, out = run([venv["python"], "-c", probe], env=venv["env"], cwd=venv["root"])
    assert code == 0, out
    got = json.loads(out.strip().splitlines()[-1])
    assert os.path.realpath(got["file"]) == os.path.realpath(
        os.path.join(PYTHON_DIR, "dice_torch", "__init__.py")), got
    assert got["version"] == got["installed"] == dice_torch.__version__, got


@pytest.mark.parametrize("command", [
    ["bin/dice-torch-convert"], ["bin/dice-torch-train", "--help"],
    ["bin/python", "-m", "dice_torch.convert"], ["bin/python", "-m", "dice_torch.train", "--help"]],
    ids=["dice-torch-convert", "dice-torch-train", "python -m dice_torch.convert",
         "python -m dice_torch.train"])
def test_venv_console_scripts_and_modules_run(venv, command):
    argv = [os.path.join(venv["path"], command[0])] + command[1:]
    code, out = run(argv, env=venv["env"], cwd=venv["root"])
    name = "dice-torch-train" if "train" in " ".join(command) else "dice-torch-convert"
    if command[-1] == "--help":
        assert code == 0 and "--stage" in out, out
        expected = name if command[0] != "bin/python" else "python3 -m dice_torch.train"
        assert out.startswith(f"usage: {expected} "), out
    else:  # no arguments: the usage, exit 1
        assert code == 1 and "to-torch" in out and "to-dice" in out, out


def test_install_leaves_nothing_in_python(venv):
    after = python_entries()
    assert after == venv["before"], f"python/ before the install: {venv['before']}, after: {after}"
    code, out = run(["git", "-C", SOURCE_DIR, "status", "--porcelain", "--ignored", "--", "python"])
    if code == 0:  # in a git checkout: nothing ignored (egg-info, build/) there either
        junk = [line for line in out.splitlines() if line.startswith("!!")
                and "__pycache__" not in line]
        assert not junk, f"left in python/: {junk}"


def test_pyproject_reads_its_version_from_dice_torch():
    try:
        import tomllib
    except ImportError:  # Python < 3.11
        pytest.skip("tomllib is Python 3.11's")
    with open(os.path.join(PYTHON_DIR, "pyproject.toml"), "rb") as f:
        project = tomllib.load(f)
    assert project["project"]["name"] == "dice-torch"
    assert "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "dice_torch.__version__"}
    try:
        installed = importlib.metadata.version("dice-torch")
    except importlib.metadata.PackageNotFoundError:
        installed = None
    assert installed in (None, dice_torch.__version__), \
        f"the installed dice-torch is {installed}, this dice_torch {dice_torch.__version__}: " \
        "reinstall (docs/pytorch.md, Install)"


def test_version_is_the_release_dice_version_names(dice):
    r = subprocess.run([dice, "--version"], stdout=subprocess.PIPE, text=True)
    assert r.returncode == 0 and r.stdout.strip() == f"dice {dice_torch.__version__}", \
        f"dice --version says {r.stdout.strip()!r}, dice_torch.__version__ is " \
        f"{dice_torch.__version__!r}"
