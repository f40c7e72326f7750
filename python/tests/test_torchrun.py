"""dice_torch.train under `torchrun --nproc_per_node 2 -m dice_torch.train` (gloo, CPU) on a
synthetic scene (CTest: python_torchrun).

1. stage 1 (tiny config, dropout 0) on 2 processes equals the same run in 1 process (the global
   batch is split, DDP averages: the weights agree to float rounding), and both equal the
   same run of the C++ `dice train`;
2. a run stopped after 2 steps and resumed from its checkpoint ends with the same weights as
   the uninterrupted run, bit for bit;
3. stage 2 on 2 processes from the stage-1 output, close to `dice train --stage scorer` (the
   candidates are drawn by each side in float, so not to the last bit);
4. stage 1 continued (--init) from the C++-trained assets/models/tiny-eth.safetensors;
and `dice model info` and `dice predict` accept every output. The runs are shared by the tests
(each is made once, when a test first needs it).
"""
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import pytest

np = pytest.importorskip("numpy")
pytest.importorskip("torch")

from checks import module_command  # noqa: E402

from dice_torch import safetensors_io  # noqa: E402
from dice_torch.config import ModelConfig  # noqa: E402

TORCHRUN = shutil.which("torchrun", path="/usr/bin:" + os.environ.get("PATH", ""))


def run(cmd, what, timeout=150, env=None):
    """Output goes to a file, not a pipe (a worker that outlives torchrun must not keep the
    test waiting for EOF); a stuck run is killed with its whole process group."""
    start = time.time()
    with tempfile.TemporaryFile("w+") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, text=True,
                                preexec_fn=os.setsid, env=env)  # its own process group
        try:
            code = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            code = None
        out.seek(0)
        text = out.read()
    print(f"[{time.time() - start:5.1f} s] {what}", flush=True)
    assert code is not None, f"no result after {timeout} s: {' '.join(cmd)}\n{text}"
    assert code == 0, f"exit {code}: {' '.join(cmd)}\n{text}"
    return text


def max_diff(a, b):
    ta, _ = safetensors_io.read(a)
    tb, _ = safetensors_io.read(b)
    assert sorted(ta) == sorted(tb), f"{a} and {b} hold different tensors"
    return max(float(np.max(np.abs(ta[k] - tb[k]))) for k in ta)


class Runs:
    """The trainings the tests compare, each run once, when first asked for."""

    def __init__(self, dice, source, work):
        self.dice, self.source, self.work = dice, source, work
        self.port = 29400 + os.getpid() % 500
        self.done = {}
        self.scene = os.path.join(work, "pedestrians.json")
        run([dice, "synth", "--kind", "pedestrians", "--seed", "2", "--steps", "60", "--groups",
             "4", "--out", self.scene], "dice synth")
        config = os.path.join(work, "tiny_dropout0.json")
        with open(config, "w") as f:
            f.write(ModelConfig.tiny().copy(dropout=0.0).to_json_text())
        self.common = ["--scene", self.scene, "--config", config, "--limit", "96",
                       "--val-limit", "32", "--threads", "1"]

    def path(self, name):
        return os.path.join(self.work, name + ".safetensors")

    def once(self, name, make):
        if name not in self.done:
            make(self.path(name))
            self.done[name] = self.path(name)
        return self.done[name]

    def train(self, args, what):
        """One process: python3 -m dice_torch.train."""
        return run(module_command("dice_torch.train", "--device", "cpu", *args), what)

    def torchrun(self, args, what):
        # Debian's torch 1.13 on Python 3.11: the default --redirects/--tee value 0 does not
        # parse (IntFlag iteration skips 0), so name a real stream; 2 sends stderr to the log
        # dir and the console. -m: each worker runs `python -u -m dice_torch.train`, with this
        # interpreter (PYTHON_EXEC; /usr/bin/torchrun would start /usr/bin/python3, which does
        # not see a venv's package). --device cpu: the gloo path, also on a machine with GPUs.
        self.port += 1
        launcher = [TORCHRUN] if TORCHRUN else [sys.executable, "-m", "torch.distributed.run"]
        env = dict(os.environ, PYTHON_EXEC=sys.executable)
        return run(launcher + ["--nproc_per_node", "2", "--master_addr", "127.0.0.1",
                               "--master_port", str(self.port), "--redirects", "2", "--tee", "2",
                               "--log_dir", os.path.join(self.work, "torchrun_logs"),
                               "-m", "dice_torch.train", "--device", "cpu"] + args, what, env=env)

    def one(self):
        return self.once("one", lambda out: self.train(
            ["--stage", "denoiser", "--epochs", "2", "--out", out] + self.common,
            "stage 1, 1 process, 2 epochs"))

    def two(self):
        return self.once("two", lambda out: self.torchrun(
            ["--stage", "denoiser", "--epochs", "2", "--out", out] + self.common,
            "stage 1, torchrun 2 processes, 2 epochs"))

    def cpp(self):
        return self.once("cpp", lambda out: run(
            [self.dice, "train", "--stage", "denoiser", "--epochs", "2", "--out", out]
            + self.common, "stage 1, dice train (C++), 2 epochs"))

    def scorer(self):
        two = self.two()
        return self.once("scorer", lambda out: self.torchrun(
            ["--stage", "scorer", "--init", two, "--samples", "8", "--steps", "5", "--epochs",
             "1", "--out", out, "--scene", self.scene, "--limit", "64", "--val-limit", "16"],
            "stage 2, torchrun 2 processes"))

    def cpp_scorer(self):
        two = self.two()
        return self.once("cpp_scorer", lambda out: run(
            [self.dice, "train", "--stage", "scorer", "--init", two, "--samples", "8", "--steps",
             "5", "--epochs", "1", "--out", out, "--scene", self.scene, "--limit", "64",
             "--val-limit", "16"], "stage 2, dice train (C++)"))

    def continued(self):
        return self.once("continued", lambda out: self.train(
            ["--stage", "denoiser", "--init",
             os.path.join(self.source, "assets", "models", "tiny-eth.safetensors"), "--epochs",
             "1", "--scene", self.scene, "--limit", "32", "--val-limit", "16", "--out", out],
            "stage 1 continued from tiny-eth.safetensors (--init)"))


@pytest.fixture(scope="module")
def runs(dice, source_dir, work):
    return Runs(dice, source_dir, work)


def test_two_torchrun_processes_train_the_weights_of_one_process(runs):
    d = max_diff(runs.one(), runs.two())
    print(f"    1 vs 2 processes: max weight difference {d:.2e}")
    assert d <= 1e-6, f"2-process weights differ from 1-process by {d:.2e} (> 1e-6)"


def test_python_training_equals_dice_train_with_dropout_off(runs):
    # With dropout off nothing random differs (init bytes, epoch order, η and ε draws), so the
    # weights agree to float rounding.
    d = max_diff(runs.one(), runs.cpp())
    print(f"    dice_torch.train vs dice train: max weight difference {d:.2e}")
    assert d <= 1e-6, f"dice_torch.train's weights differ from dice train's by {d:.2e} (> 1e-6)"


def test_stopped_and_resumed_run_equals_the_uninterrupted_one_bit_for_bit(runs):
    # In one process (cheaper than two more torchrun starts); the checkpoint logic is the same
    # for any process count.
    resumed = runs.path("resumed")
    runs.train(["--stage", "denoiser", "--epochs", "2", "--out", resumed, "--stop-after-steps",
                "2"] + runs.common, "stage 1, 1 process, stopped after 2 steps")
    assert not os.path.exists(resumed) and os.path.exists(resumed + ".torch.ckpt"), \
        "a stopped run must leave a checkpoint and no weights"
    runs.train(["--stage", "denoiser", "--epochs", "2", "--out", resumed, "--resume"]
               + runs.common, "stage 1, 1 process, resumed")
    d = max_diff(runs.one(), resumed)
    print(f"    resumed vs uninterrupted: max weight difference {d:.2e}")
    assert d == 0.0, f"the resumed run differs from the uninterrupted one by {d:.2e}"


def test_stage2_on_two_processes_is_close_to_dice_train_stage_scorer(runs):
    d = max_diff(runs.scorer(), runs.cpp_scorer())
    print(f"    stage 2, torchrun vs dice train: max weight difference {d:.2e} (candidates "
          "drawn in float on each side)")
    assert d <= 2e-4, f"stage-2 weights differ from dice train's by {d:.2e} (> 2e-4)"


@pytest.mark.parametrize("output", ["two", "scorer", "continued"])
def test_dice_model_info_and_predict_accept_the_trained_weights(runs, output):
    model = getattr(runs, output)()
    out = run([runs.dice, "model", "info", "--model", model],
              f"dice model info {os.path.basename(model)}")
    assert "tensors" in out, f"dice model info said\n{out}"
    trace = model + ".trace.json"
    run([runs.dice, "predict", "--model", model, "--scene", runs.scene, "--samples", "10",
         "--steps", "10", "--k", "3", "--json", trace], f"dice predict with {output}")
    assert os.path.getsize(trace), f"no trace from {model}"
