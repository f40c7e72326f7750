"""The example of docs/pytorch.md ("A complete example: one ETH window") runs as written and
says what the page says (CTest: python_docs_example; needs ETH/UCY).

The page's python blocks are taken from the page itself, so the page stays true: the first is
run as a script with this interpreter from a folder that holds `assets/` (a link to the
repository's) with DICE_DATA set, as a reader at the repository root runs it; its trace is
compared with `dice predict --json` for the same window and flags, field for field
(parity.compare_traces), and drawn by `dice render --trace`. The matplotlib block, appended to
the first, runs where matplotlib is importable.
"""
import importlib.util
import os
import re
import subprocess
import sys

import pytest

pytest.importorskip("torch")

from checks import SOURCE_DIR, run  # noqa: E402

from dice_torch import recorder  # noqa: E402
from dice_torch.parity import compare_traces  # noqa: E402

PAGE = os.path.join(SOURCE_DIR, "docs", "pytorch.md")
SECTION = "## A complete example: one ETH window"
TRACE = "out/eth_test_160.json"
# The dice command the page says writes the same trace (relative paths, as the example's).
DICE_PREDICT = ["predict", "--model", "assets/models/eth.safetensors", "--fold", "eth",
                "--split", "test", "--index", "160", "--samples", "20", "--steps", "10",
                "--k", "5"]


def example_blocks():
    with open(PAGE) as f:
        text = f.read()
    assert SECTION in text, f"docs/pytorch.md has no section {SECTION!r}"
    section = text.split(SECTION, 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 2, f"{SECTION!r}: expected 2 python blocks, found {len(blocks)}"
    return blocks


def run_example(code, folder, eth_data, name):
    os.makedirs(folder, exist_ok=True)
    link = os.path.join(folder, "assets")
    if not os.path.lexists(link):
        os.symlink(os.path.join(SOURCE_DIR, "assets"), link)
    script = os.path.join(folder, name)
    with open(script, "w") as f:
        f.write(code)
    env = dict(os.environ, DICE_DATA=eth_data, MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, name], cwd=folder, env=env, stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True, timeout=240)
    print(r.stdout)
    assert r.returncode == 0, f"docs/pytorch.md's example failed (exit {r.returncode}):\n{r.stdout}"
    return r.stdout


@pytest.fixture(scope="module")
def example(eth_data, work):
    """The first block run once: (its folder, its output)."""
    folder = os.path.join(work, "example")
    return folder, run_example(example_blocks()[0], folder, eth_data, "example.py")


def test_pytorch_md_example_runs_as_written_and_writes_its_trace(example):
    folder, output = example
    assert "wrote out/eth_test_160.json" in output and "kept 5 of 20 samples" in output, output
    doc = recorder.read_trace(os.path.join(folder, TRACE))
    assert recorder.trace_form(doc) == "dice"
    assert len(doc["steps"]) == 10 and "future" in doc["sample"]


def test_pytorch_md_example_trace_is_the_one_dice_predict_writes(example, dice, eth_data):
    folder, _ = example
    theirs = os.path.join(folder, "out", "dice_predict_160.json")
    r = subprocess.run([dice] + DICE_PREDICT + ["--data", eth_data, "--json", theirs], cwd=folder,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert r.returncode == 0, r.stdout
    # Raises ParityError naming the first field that differs past the free-run bounds.
    compare_traces(recorder.read_trace(os.path.join(folder, TRACE)),
                   recorder.read_trace(theirs))


def test_pytorch_md_example_trace_is_drawn_by_dice_render(example, dice):
    folder, _ = example
    png = os.path.join(folder, "out", "eth_test_160.png")
    code, out = run([dice, "render", "--trace", os.path.join(folder, TRACE), "--out", png])
    assert code == 0 and os.path.getsize(png), out


def test_pytorch_md_matplotlib_example_plots_the_prediction(eth_data, work):
    if importlib.util.find_spec("matplotlib") is None:
        pytest.skip("matplotlib is not importable (Debian: python3-matplotlib); the page's plot "
                    "block was not run")
    first, plot = example_blocks()
    folder = os.path.join(work, "plot")
    run_example(first + "\n" + plot, folder, eth_data, "example_plot.py")
    png = os.path.join(folder, "out", "eth_test_160_plot.png")
    with open(png, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
