"""CTest: python/train.py under `torchrun --nproc_per_node 2` (gloo, CPU) on a synthetic scene.

usage: test_torchrun.py DICE_BINARY SOURCE_DIR WORK_DIR
1. stage 1 (tiny config, dropout 0) on 2 processes equals the same run in 1 process (the global
   batch is split, DDP averages: the weights agree to float rounding), and both equal the
   same run of the C++ `dice train`;
2. a run stopped after 2 steps and resumed from its checkpoint ends with the same weights as
   the uninterrupted run, bit for bit;
3. stage 2 on 2 processes from the stage-1 output, close to `dice train --stage scorer` (the
   candidates are drawn by each side in float, so not to the last bit);
4. stage 1 continued (--init) from the C++-trained assets/models/tiny-eth.safetensors;
and `dice model info` and `dice predict` accept every output.
"""
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))
import numpy as np  # noqa: E402

from dice_torch import safetensors_io  # noqa: E402
from dice_torch.config import ModelConfig  # noqa: E402

TORCHRUN = shutil.which("torchrun", path="/usr/bin:" + os.environ.get("PATH", "")) or "torchrun"


def run(cmd, what, timeout=150):
    """Output goes to a file, not a pipe (a worker that outlives torchrun must not keep the
    test waiting for EOF); a stuck run is killed with its whole process group."""
    start = time.time()
    with tempfile.TemporaryFile("w+") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        try:
            code = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            code = None
        out.seek(0)
        text = out.read()
    print(f"[{time.time() - start:5.1f} s] {what}", flush=True)
    if code is None:
        sys.exit(f"FAILED: no result after {timeout} s: {' '.join(cmd)}\n{text}")
    if code != 0:
        sys.exit(f"FAILED ({code}): {' '.join(cmd)}\n{text}")
    return text


def torchrun(args, port, what, work):
    # Debian's torch 1.13 on Python 3.11: the default --redirects/--tee value 0 does not parse
    # (IntFlag iteration skips 0), so name a real stream; 2 sends stderr to the log dir and the
    # console.
    # --device cpu: the gloo path under test, also on a machine that has GPUs.
    return run([TORCHRUN, "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
                "--master_port", str(port), "--redirects", "2", "--tee", "2",
                "--log_dir", os.path.join(work, "torchrun_logs"), TRAIN, "--device", "cpu"]
               + args, what)


def max_diff(a, b):
    ta, _ = safetensors_io.read(a)
    tb, _ = safetensors_io.read(b)
    if sorted(ta) != sorted(tb):
        sys.exit(f"FAILED: {a} and {b} hold different tensors")
    return max(float(np.max(np.abs(ta[k] - tb[k]))) for k in ta)


def accepted_by_dice(dice, model, scene):
    out = run([dice, "model", "info", "--model", model], f"dice model info {os.path.basename(model)}")
    if "tensors" not in out:
        sys.exit(f"FAILED: dice model info said\n{out}")
    trace = model + ".trace.json"
    run([dice, "predict", "--model", model, "--scene", scene, "--samples", "10", "--steps", "10",
         "--k", "3", "--json", trace], f"dice predict with {os.path.basename(model)}")
    if not os.path.getsize(trace):
        sys.exit(f"FAILED: no trace from {model}")


def main():
    global TRAIN
    dice, source, work = sys.argv[1:4]
    TRAIN = os.path.join(source, "python", "train.py")
    if os.path.isdir(work):
        shutil.rmtree(work)
    os.makedirs(work)
    port = 29400 + os.getpid() % 500
    scene = os.path.join(work, "pedestrians.json")
    run([dice, "synth", "--kind", "pedestrians", "--seed", "2", "--steps", "60", "--groups", "4",
         "--out", scene], "dice synth")
    config = os.path.join(work, "tiny_dropout0.json")
    with open(config, "w") as f:
        f.write(ModelConfig.tiny().copy(dropout=0.0).to_json_text())
    common = ["--scene", scene, "--config", config, "--limit", "96", "--val-limit", "32",
              "--threads", "1"]

    one = os.path.join(work, "one.safetensors")
    run([sys.executable, TRAIN, "--device", "cpu", "--stage", "denoiser", "--epochs", "2", "--out", one] + common,
        "stage 1, 1 process, 2 epochs")
    two = os.path.join(work, "two.safetensors")
    torchrun(["--stage", "denoiser", "--epochs", "2", "--out", two] + common, port,
             "stage 1, torchrun 2 processes, 2 epochs", work)
    d = max_diff(one, two)
    print(f"    1 vs 2 processes: max weight difference {d:.2e}")
    if not d <= 1e-6:
        sys.exit(f"FAILED: 2-process weights differ from 1-process by {d:.2e} (> 1e-6)")

    # The same run by the C++ trainer: with dropout off nothing random differs (init bytes,
    # epoch order, η and ε draws), so the weights agree to float rounding.
    cpp = os.path.join(work, "cpp.safetensors")
    run([dice, "train", "--stage", "denoiser", "--epochs", "2", "--out", cpp] + common,
        "stage 1, dice train (C++), 2 epochs")
    d = max_diff(one, cpp)
    print(f"    python/train.py vs dice train: max weight difference {d:.2e}")
    if not d <= 1e-6:
        sys.exit(f"FAILED: train.py's weights differ from dice train's by {d:.2e} (> 1e-6)")

    # Stop and resume in one process (cheaper than two more torchrun starts); the checkpoint
    # logic is the same for any process count.
    resumed = os.path.join(work, "resumed.safetensors")
    run([sys.executable, TRAIN, "--device", "cpu", "--stage", "denoiser", "--epochs", "2", "--out", resumed,
         "--stop-after-steps", "2"] + common, "stage 1, 1 process, stopped after 2 steps")
    if os.path.exists(resumed) or not os.path.exists(resumed + ".torch.ckpt"):
        sys.exit("FAILED: a stopped run must leave a checkpoint and no weights")
    run([sys.executable, TRAIN, "--device", "cpu", "--stage", "denoiser", "--epochs", "2", "--out", resumed,
         "--resume"] + common, "stage 1, 1 process, resumed")
    d = max_diff(one, resumed)
    print(f"    resumed vs uninterrupted: max weight difference {d:.2e}")
    if d != 0.0:
        sys.exit(f"FAILED: the resumed run differs from the uninterrupted one by {d:.2e}")

    scorer = os.path.join(work, "scorer.safetensors")
    torchrun(["--stage", "scorer", "--init", two, "--samples", "8", "--steps", "5", "--epochs",
              "1", "--out", scorer, "--scene", scene, "--limit", "64", "--val-limit", "16"],
             port + 1, "stage 2, torchrun 2 processes", work)

    cpp_scorer = os.path.join(work, "cpp_scorer.safetensors")
    run([dice, "train", "--stage", "scorer", "--init", two, "--samples", "8", "--steps", "5",
         "--epochs", "1", "--out", cpp_scorer, "--scene", scene, "--limit", "64",
         "--val-limit", "16"], "stage 2, dice train (C++)")
    d = max_diff(scorer, cpp_scorer)
    print(f"    stage 2, torchrun vs dice train: max weight difference {d:.2e} (candidates "
          "drawn in float on each side)")
    if not d <= 2e-4:
        sys.exit(f"FAILED: stage-2 weights differ from dice train's by {d:.2e} (> 2e-4)")

    cont = os.path.join(work, "continued.safetensors")
    run([sys.executable, TRAIN, "--device", "cpu", "--stage", "denoiser", "--init",
         os.path.join(source, "assets", "models", "tiny-eth.safetensors"), "--epochs", "1",
         "--scene", scene, "--limit", "32", "--val-limit", "16", "--out", cont],
        "stage 1 continued from tiny-eth.safetensors (--init)")
    for model in (two, scorer, cont):
        accepted_by_dice(dice, model, scene)
    print("torchrun checks passed")


if __name__ == "__main__":
    main()
