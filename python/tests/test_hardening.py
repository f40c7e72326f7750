"""What the Python readers and writers refuse (docs/pytorch.md, "Files"; CTest:
python_hardening). Only the tests that compare with dice need the binary.

- no code from a .pt file: a pickle whose unpickling would run a command, given to
  dice_torch.convert to-dice and as a dice_torch.train --resume checkpoint, is refused in one
  line and the command never runs; no torch.load in python/ lacks weights_only=True; a training
  checkpoint still resumes (bit for bit) and an old-format one is refused by name;
- one training per --out: with OUT.lock held (flock, as `dice train` holds it) dice_torch.train
  is refused in one line naming the holder's PID and writes nothing; files.FileLock writes its
  PID, refuses a second holder and keeps `dice train` out; released, the run goes ahead;
- outputs: /dev/null is written through and stays a character device, a FIFO with a reader
  receives the bytes, one without a reader is one line (also as the training log), /dev/stdout
  (a pipe or a file) is written through, a symbolic link is kept and its target (existing or
  not) replaced, a 250-byte file name works, a directory or socket is refused, the replaced
  file's mode is kept, a dead process's temporary is removed;
- inputs: an output equal to the input (same path, ./path, symbolic or hard link) is refused
  before anything is written, in both directions; a FIFO input returns at once; /dev/zero, a
  directory and a file past the 4 GiB limit are refused; crafted safetensors and .pt files
  (truncated, garbage, header past the end, header not an object, deep nesting, a config
  asking for 2^35 parameters, wrong dtypes, a list, a dict without state_dict, non-tensor
  values, a storage larger than its record, TorchScript, legacy and compressed archives, …)
  each give exit 1, exactly one line on stderr and no traceback;
- ModelConfig.param_count equals the tensors DiceNet allocates, and the count `dice` refuses
  a config with.
"""
import ast
import fcntl
import io
import json
import os
import resource
import shutil
import socket
import stat
import subprocess
import sys
import threading
import zipfile

import pytest

torch = pytest.importorskip("torch")

from checks import PYTHON_DIR, module_command  # noqa: E402

import dice_torch  # noqa: E402
from dice_torch import files, safetensors_io  # noqa: E402
from dice_torch.config import ModelConfig  # noqa: E402
from dice_torch.model import DiceNet  # noqa: E402

CONVERT = module_command("dice_torch.convert")
TRAIN = module_command("dice_torch.train")


class Evil:
    """Unpickling this runs `touch MARKER` (what weights_only=True must never allow)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch '{self.marker}'",))


def run(cmd, timeout=60, memory=3 << 30):
    """(exit code, stdout, stderr); a command still running after timeout is a failure. A Python
    command's address space is limited (a reader that read /dev/zero to the end fails, not the
    machine); the dice binary's is not: built with AddressSanitizer it reserves terabytes of
    shadow address space at start, which no such limit allows."""
    python = "python" in os.path.basename(str(cmd[0]))

    def limit():
        if memory and python:
            resource.setrlimit(resource.RLIMIT_AS, (memory, memory))

    try:
        r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           timeout=timeout, stdin=subprocess.DEVNULL, preexec_fn=limit)
    except subprocess.TimeoutExpired:
        return None, "", f"no result after {timeout} s"
    return r.returncode, r.stdout, r.stderr


def refusals(checks):
    """one_line_refusal(code, err, fragment, what, must_not_exist=None): a check that a command
    was refused (exit ≠ 0) with exactly one line on stderr holding fragment, no traceback, and
    left must_not_exist unwritten."""
    def one_line_refusal(code, err, fragment, what, must_not_exist=None):
        lines = err.splitlines()
        ok = (code is not None and code != 0 and len(lines) == 1 and "Traceback" not in err
              and fragment in err)
        if must_not_exist is not None:
            ok = ok and not os.path.lexists(must_not_exist)
        checks.check(ok, f"{what}: exit {code}, {len(lines)} line(s): {err.strip()[:300]}")
    return one_line_refusal


def read_bytes(path):
    with open(path, "rb") as f:
        return f.read()


def torch_bytes(obj, **kwargs):
    buffer = io.BytesIO()
    torch.save(obj, buffer, **kwargs)
    return buffer.getvalue()


def rezip(blob, compression=zipfile.ZIP_STORED, edit=None):
    """The records of a torch.save zip written again, optionally compressed or edited."""
    src = zipfile.ZipFile(io.BytesIO(blob))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=compression) as dst:
        for info in src.infolist():
            content = src.read(info.filename)
            if edit is not None:
                content = edit(info.filename, content)
            dst.writestr(info.filename, content)
    return out.getvalue()


def refuse_conversions(checks, W, cases, direction, source_ext, target_ext, label):
    """dice_torch.convert DIRECTION refuses each crafted input with one line naming the file."""
    for what, (blob, fragment) in cases.items():
        path = W("crafted" + source_ext)
        with open(path, "wb") as f:
            f.write(blob)
        out = W("crafted_out" + target_ext)
        if os.path.lexists(out):  # each case on its own
            os.unlink(out)
        code, _, err = run(CONVERT + [direction, path, out])
        refusals(checks)(code, err, fragment, f"{label} {what}", must_not_exist=out)
        checks.check(path in err, f"{label} {what}: the message names the file")


class Setup:
    """What the tests share: the bundled tiny model and scene, the tiny model as a .pt file
    (dice_torch.convert to-torch), a .pt whose unpickling would touch MARKER, a dropout-0 tiny
    config and the training command on it."""

    def __init__(self, source, work):
        self.work = work
        self.tiny = os.path.join(source, "assets", "models", "tiny.safetensors")
        self.scene = os.path.join(source, "assets", "scenes", "pedestrians.json")
        self.tiny_bytes = read_bytes(self.tiny)
        self.good_pt = os.path.join(work, "good.pt")
        code, _, err = run(CONVERT + ["to-torch", self.tiny, self.good_pt])
        assert code == 0, f"dice_torch.convert to-torch of the bundled tiny model: {err}"
        self.good_pt_bytes = read_bytes(self.good_pt)
        self.marker = os.path.join(work, "MARKER")
        self.evil = os.path.join(work, "evil.pt")
        with open(self.evil, "wb") as f:
            f.write(torch_bytes({"format": "dice-torch-v1", "dice_config": "{}",
                                 "state_dict": {}, "payload": Evil(self.marker)}))
        self.config0 = os.path.join(work, "tiny_dropout0.json")
        with open(self.config0, "w") as f:
            f.write(ModelConfig.tiny().copy(dropout=0.0).to_json_text())
        self.common = TRAIN + ["--device", "cpu", "--stage", "denoiser", "--epochs", "2",
                               "--scene", self.scene, "--config", self.config0, "--limit", "48",
                               "--val-limit", "16", "--threads", "1"]


@pytest.fixture(scope="module")
def h(source_dir, work):
    return Setup(source_dir, work)


@pytest.fixture
def W(tmp_path):
    """A path in this test's own folder."""
    return lambda name: str(tmp_path / name)


def test_a_pt_file_whose_unpickling_runs_a_command_is_refused_by_convert(h, W, checks):
    check, one_line_refusal = checks.check, refusals(checks)
    marker, evil = h.marker, h.evil
    out = W("evil_out.safetensors")
    code, _, err = run(CONVERT + ["to-dice", evil, out])
    one_line_refusal(code, err, "weights_only", "a .pt whose unpickling runs a command",
                     must_not_exist=out)
    check(not os.path.exists(marker), "the command in evil.pt did not run (no MARKER)")
    checks.finish()


def test_a_checkpoint_whose_unpickling_runs_a_command_is_refused_by_resume(h, W, checks):
    check, one_line_refusal = checks.check, refusals(checks)
    marker, evil, common = h.marker, h.evil, h.common
    resumed_out = W("evil_resume.safetensors")
    shutil.copyfile(evil, resumed_out + ".torch.ckpt")
    code, _, err = run(common + ["--out", resumed_out, "--resume"], timeout=120, memory=None)
    one_line_refusal(code, err, "weights_only", "dice_torch.train --resume from a checkpoint "
                     "that runs a command")
    check(not os.path.exists(marker), "the command in the checkpoint did not run (no MARKER)")
    checks.finish()


def test_every_torch_load_in_python_passes_weights_only():
    loads = []
    roots = {os.path.realpath(PYTHON_DIR), os.path.realpath(os.path.dirname(dice_torch.__file__))}
    for top in sorted(roots):
        for root, _, names in os.walk(top):
            for name in names:
                if name.endswith(".py"):
                    with open(os.path.join(root, name)) as f:
                        tree = ast.parse(f.read())
                    for node in ast.walk(tree):
                        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                                and node.func.attr == "load"
                                and isinstance(node.func.value, ast.Name)
                                and node.func.value.id == "torch"):
                            loads.append((f"{name}:{node.lineno}", any(
                                k.arg == "weights_only" and isinstance(k.value, ast.Constant)
                                and k.value.value is True for k in node.keywords)))
    assert loads and all(ok for _, ok in loads), \
        f"a torch.load call in python/ without weights_only=True: {loads}"


def test_a_training_checkpoint_loads_weights_only_and_resumes_bit_for_bit(h, W, checks):
    check = checks.check
    common = h.common
    one, res = W("one.safetensors"), W("res.safetensors")
    code1, _, err1 = run(common + ["--out", one], timeout=120, memory=None)
    code2, _, err2 = run(common + ["--out", res, "--stop-after-steps", "2"], timeout=120,
                          memory=None)
    ckpt_ok = False
    if code2 == 0 and os.path.exists(res + ".torch.ckpt"):
        try:
            ck = torch.load(res + ".torch.ckpt", weights_only=True)
            ckpt_ok = ck.get("format") == "dice-torch-checkpoint-v2"
        except Exception as e:  # noqa: BLE001 - reported by the check below
            print(f"     torch.load(weights_only=True): {' '.join(str(e).split())[-200:]}")
    code3, _, err3 = run(common + ["--out", res, "--resume"], timeout=120, memory=None)
    same = False
    if code1 == code2 == code3 == 0 and os.path.exists(res):
        ta, _ = safetensors_io.read(one)
        tb, _ = safetensors_io.read(res)
        same = sorted(ta) == sorted(tb) and all((ta[k] == tb[k]).all() for k in ta)
    check(ckpt_ok, "a training checkpoint loads with torch.load(weights_only=True)")
    check(same, "stopped after 2 steps and resumed = uninterrupted, bit for bit "
          f"({(err1 + err2 + err3).strip()[-300:]})")
    checks.finish()


def test_an_old_format_checkpoint_is_refused_by_name(h, W, checks):
    one_line_refusal = refusals(checks)
    common = h.common
    old = W("old.safetensors")
    with open(old + ".torch.ckpt", "wb") as f:
        f.write(torch_bytes({"format": "dice-torch-checkpoint-v1", "options": {"lr": 5e-4}}))
    code, _, err = run(common + ["--out", old, "--resume"], timeout=120, memory=None)
    one_line_refusal(code, err, "dice-torch-checkpoint-v1", "a v1 checkpoint (pickled floats)")
    checks.finish()


def test_a_held_out_lock_refuses_training_naming_the_holder_and_releases(h, W, checks):
    """The lock of `dice train`: flock on OUT.lock with the holder's PID in it. Held here by the
    test process as the C++ FileLock holds it, dice_torch.train is refused naming this PID."""
    check, one_line_refusal = checks.check, refusals(checks)
    common = h.common
    locked = W("locked.safetensors")
    lock_fd = os.open(locked + ".lock", os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    fcntl.flock(lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    os.ftruncate(lock_fd, 0)
    os.pwrite(lock_fd, f"{os.getpid()}\n".encode(), 0)
    code, _, err = run(common + ["--out", locked], timeout=120, memory=None)
    one_line_refusal(code, err, f"--out {locked} is in use by another process (PID "
                     f"{os.getpid()}), which holds {locked}.lock; wait for it to finish or "
                     "choose another path", "dice_torch.train on an --out another process holds",
                     must_not_exist=locked)
    check(not os.path.exists(locked + ".log.jsonl"), "the refused run wrote no training log")
    os.close(lock_fd)
    code, _, err = run(common + ["--out", locked, "--epochs", "1"], timeout=120, memory=None)
    check(code == 0 and os.path.exists(locked),
          f"once the lock is released, dice_torch.train on the same --out runs "
          f"({err.strip()[-200:]})")
    checks.finish()


def test_file_lock_writes_its_pid_and_refuses_a_second_holder(W, checks):
    check = checks.check
    locked = W("locked.safetensors")
    with files.FileLock(locked + ".lock", f"--out {locked}"):
        with open(locked + ".lock") as f:
            check(f.read() == f"{os.getpid()}\n", "files.FileLock writes its PID into the lock")
        try:
            files.FileLock(locked + ".lock", f"--out {locked}")
            check(False, "a second files.FileLock on the same file is refused")
        except files.FileError as e:
            check(f"(PID {os.getpid()})" in str(e) and "\n" not in str(e),
                  f"a second files.FileLock on the same file is refused: {e}")
    checks.finish()


def test_dice_train_is_refused_while_file_lock_holds_the_lock(dice, h, W):
    locked = W("locked.safetensors")
    with files.FileLock(locked + ".lock", f"--out {locked}"):
        code, _, err = run([dice, "train", "--stage", "denoiser", "--config", "tiny",
                            "--scene", h.scene, "--epochs", "1", "--limit", "8",
                            "--out", locked], timeout=60)
    assert code == 1 and f"(PID {os.getpid()}), which holds {locked}.lock" in err, err


def test_output_dev_null_and_fifos_are_written_through_or_refused_in_one_line(h, W, checks):
    check, one_line_refusal = checks.check, refusals(checks)
    good_pt, tiny_bytes, common = h.good_pt, h.tiny_bytes, h.common
    code, _, err = run(CONVERT + ["to-dice", good_pt, "/dev/null"])
    check(code == 0 and stat.S_ISCHR(os.stat("/dev/null").st_mode),
          f"output /dev/null: written through, still a character device ({err.strip()})")

    fifo = W("out.fifo")
    os.mkfifo(fifo)
    received = []

    def reader():
        with open(fifo, "rb") as f:
            received.append(f.read())

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    code, _, err = run(CONVERT + ["to-dice", good_pt, fifo])
    thread.join(timeout=30)
    check(code == 0 and received == [tiny_bytes] and stat.S_ISFIFO(os.stat(fifo).st_mode),
          f"output FIFO with a reader: it receives the file's bytes, stays a FIFO ({err.strip()})")
    code, _, err = run(CONVERT + ["to-dice", good_pt, fifo], timeout=30)
    one_line_refusal(code, err, f"{fifo}: is a FIFO with no reader", "output FIFO without a reader")

    log_fifo = W("fifo_log.safetensors")
    os.mkfifo(log_fifo + ".log.jsonl")
    code, _, err = run(common + ["--out", log_fifo], timeout=60, memory=None)
    one_line_refusal(code, err, "is a FIFO with no reader", "dice_torch.train with a FIFO as its "
                     "log and no reader", must_not_exist=log_fifo)
    checks.finish()


def test_output_dev_stdout_is_written_through_onto_a_pipe_or_a_file(h, W, checks):
    """/dev/stdout names a descriptor: written through it (a pipe, or the file the shell opened,
    which keeps its inode and gets the bytes before what is printed after them)."""
    check = checks.check
    good_pt, tiny_bytes = h.good_pt, h.tiny_bytes
    piped = subprocess.run(CONVERT + ["to-dice", good_pt, "/dev/stdout"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=60)
    check(piped.returncode == 0 and piped.stdout == tiny_bytes + b"wrote /dev/stdout\n",
          f"output /dev/stdout onto a pipe: the bytes go through it ({piped.stderr.strip()})")
    redirected = W("stdout.bin")
    with open(redirected, "wb") as f:
        inode = os.fstat(f.fileno()).st_ino
        code = subprocess.run(CONVERT + ["to-dice", good_pt, "/dev/stdout"], stdout=f,
                              stderr=subprocess.DEVNULL, timeout=60).returncode
    check(code == 0 and read_bytes(redirected) == tiny_bytes + b"wrote /dev/stdout\n"
          and os.stat(redirected).st_ino == inode,
          "output /dev/stdout onto a file: written through, the file not replaced")
    checks.finish()


def test_output_symbolic_links_are_kept_and_their_targets_replaced(h, W, checks):
    check = checks.check
    good_pt, tiny_bytes = h.good_pt, h.tiny_bytes
    target = W("target.safetensors")
    with open(target, "wb") as f:
        f.write(b"old contents")
    link = W("link.safetensors")
    os.symlink("target.safetensors", link)
    code, _, err = run(CONVERT + ["to-dice", good_pt, link])
    check(code == 0 and os.path.islink(link) and os.readlink(link) == "target.safetensors"
          and read_bytes(target) == tiny_bytes,
          f"output symbolic link: the link kept, its target replaced ({err.strip()})")
    dangling = W("dangling.safetensors")
    os.symlink("not_yet.safetensors", dangling)
    code, _, err = run(CONVERT + ["to-dice", good_pt, dangling])
    check(code == 0 and os.path.islink(dangling)
          and read_bytes(W("not_yet.safetensors")) == tiny_bytes,
          f"output link to a path that does not exist yet: written there, link kept "
          f"({err.strip()})")
    checks.finish()


def test_output_with_a_250_byte_file_name_leaves_no_temporary(h, W, checks):
    check = checks.check
    good_pt, tiny_bytes = h.good_pt, h.tiny_bytes
    long_name = "n" * (250 - len(".safetensors")) + ".safetensors"
    long_dir = W("long")
    os.makedirs(long_dir)
    long_path = os.path.join(long_dir, long_name)
    code, _, err = run(CONVERT + ["to-dice", good_pt, long_path])
    check(code == 0 and read_bytes(long_path) == tiny_bytes and os.listdir(long_dir) == [long_name],
          f"output with a 250-byte file name (its temporary name shortened), no temporary left "
          f"({err.strip()})")
    checks.finish()


def test_output_directory_or_socket_is_refused_in_one_line(h, W, checks):
    check, one_line_refusal = checks.check, refusals(checks)
    good_pt = h.good_pt
    out_dir = W("a_directory")
    os.makedirs(out_dir)
    code, _, err = run(CONVERT + ["to-dice", good_pt, out_dir])
    one_line_refusal(code, err, "is a directory", "output a directory")
    sock_path = W("sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.bind(sock_path)
    code, _, err = run(CONVERT + ["to-dice", good_pt, sock_path])
    one_line_refusal(code, err, "a socket", "output a socket")
    check(stat.S_ISSOCK(os.stat(sock_path).st_mode), "the socket is left in place")
    sock.close()
    checks.finish()


def test_write_atomic_keeps_the_mode_and_removes_a_dead_writers_temporary(W, checks):
    check = checks.check
    moded = W("moded.safetensors")
    with open(moded, "wb") as f:
        f.write(b"x")
    os.chmod(moded, 0o640)
    stale = moded + ".tmp.999999999.0"  # a pid above any pid_max: its writer is gone
    with open(stale, "wb") as f:
        f.write(b"half a file")
    safetensors_io.write_atomic(moded, b"new")
    check(read_bytes(moded) == b"new" and stat.S_IMODE(os.stat(moded).st_mode) == 0o640,
          "write_atomic keeps the replaced file's mode")
    check(not os.path.exists(stale), "write_atomic removes a temporary whose process is gone")
    checks.finish()


def test_output_equal_to_the_input_is_refused_before_anything_is_written(h, W, checks):
    check, one_line_refusal = checks.check, refusals(checks)
    tiny, tiny_bytes = h.tiny, h.tiny_bytes
    work = os.path.dirname(W("good.pt"))
    good_pt = W("good.pt")  # a copy: the links below are relative to this folder
    shutil.copyfile(h.good_pt, good_pt)
    good_pt_bytes = read_bytes(good_pt)
    hard = W("hard.pt")
    os.link(good_pt, hard)
    sym = W("sym.pt")
    os.symlink("good.pt", sym)
    rel = os.path.join(work, ".", "good.pt")
    for what, out in (("the same path", good_pt), ("the path through ./", rel),
                      ("a symbolic link to it", sym), ("a hard link to it", hard)):
        code, _, err = run(CONVERT + ["to-dice", good_pt, out])
        one_line_refusal(code, err, "same file as the input", f"to-dice output = input, {what}")
    check(read_bytes(good_pt) == good_pt_bytes, "the input is unchanged")
    tiny_copy = W("tiny_copy.safetensors")
    shutil.copyfile(tiny, tiny_copy)
    tiny_link = W("tiny_link.safetensors")
    os.symlink("tiny_copy.safetensors", tiny_link)
    for out in (tiny_copy, tiny_link):
        code, _, err = run(CONVERT + ["to-torch", tiny_copy, out])
        one_line_refusal(code, err, "same file as the input", f"to-torch output = input ({out})")
    check(read_bytes(tiny_copy) == tiny_bytes, "the safetensors input is unchanged")
    checks.finish()


def test_non_regular_inputs_are_refused_in_one_line_without_blocking(h, W, checks):
    one_line_refusal = refusals(checks)
    scene = h.scene
    out_dir = W("a_directory")
    os.makedirs(out_dir)
    in_fifo = W("in.fifo")
    os.mkfifo(in_fifo)
    big = W("big.bin")
    with open(big, "wb") as f:
        f.truncate((4 << 30) + 1)  # sparse: no disk used
    for direction in ("to-dice", "to-torch"):
        for what, path, fragment in (("a FIFO", in_fifo, "a FIFO"),
                                     ("/dev/zero", "/dev/zero", "a character device"),
                                     ("a directory", out_dir, "is a directory"),
                                     ("a missing file", W("missing"), "cannot open"),
                                     ("a file past 4 GiB", big, "more than this reader's limit")):
            out = W("never_written")
            if os.path.lexists(out):  # each case on its own
                os.unlink(out)
            code, _, err = run(CONVERT + [direction, path, out], timeout=30)
            one_line_refusal(code, err, fragment, f"{direction} input {what}", must_not_exist=out)
    # In a child process: an old reader would block on the FIFO (or read /dev/zero forever).
    probe = ("import sys\nfrom dice_torch import data\n"
             "try:\n    getattr(data, sys.argv[1])(sys.argv[2])\n"
             "except data.DataError as e:\n    sys.exit(str(e))\n")
    for reader in ("read_scene_json", "read_eth_ucy"):
        for path in (in_fifo, "/dev/zero"):
            code, _, err = run([sys.executable, "-c", probe, reader, path], timeout=30)
            one_line_refusal(code, err, f"{path}: is not a regular file", f"data.{reader}({path})")
    code, _, err = run(TRAIN + ["--device", "cpu", "--stage", "denoiser", "--scene", scene,
                                "--config", in_fifo, "--out", W("never.safetensors")], timeout=30)
    one_line_refusal(code, err, "a FIFO", "dice_torch.train --config FIFO")
    checks.finish()


def test_crafted_safetensors_files_are_refused_in_one_line_naming_the_file(h, W, checks):
    tiny, tiny_bytes = h.tiny, h.tiny_bytes
    tensors, meta = safetensors_io.read(tiny)
    n = int.from_bytes(tiny_bytes[:8], "little")

    def with_config(**changes):
        j = json.loads(meta["dice_config"])
        j.update(changes)
        return safetensors_io.serialize(tensors, {**meta, "dice_config": json.dumps(j)})

    def raw_header(text, body=b""):
        text = text.encode() if isinstance(text, str) else text
        return len(text).to_bytes(8, "little") + text + body

    f64 = json.loads(tiny_bytes[8:8 + n])
    first = sorted(k for k in f64 if k != "__metadata__")[0]
    f64[first]["dtype"] = "I32"
    safetensors_cases = {
        "an empty file": (b"", "shorter than"),
        "a truncated file": (tiny_bytes[:5], "shorter than"),
        "a file cut in its header": (tiny_bytes[:200], "past the end"),
        "garbage bytes": (bytes(range(256)) * 8, "header length"),
        "a header length past the end": (len(tiny_bytes).to_bytes(8, "little") + tiny_bytes[8:],
                                         "past the end"),
        "a header length of 2^63": ((1 << 63).to_bytes(8, "little") + tiny_bytes[8:],
                                    "absurdly large"),
        "a header that is a JSON array": (raw_header("[1, 2, 3]"), "must be a JSON object"),
        "a header that is a JSON string": (raw_header('"abc"'), "must be a JSON object"),
        "a header nested 100000 deep": (raw_header("[" * 100000), "not valid JSON"),
        "a header that is not UTF-8": (raw_header(b"{\xff\xfe}"), "not valid JSON"),
        "an I32 tensor": (raw_header(json.dumps(f64), tiny_bytes[8 + n:]), "I32"),
        "dice_config d_model 65536": (with_config(d_model=65536, heads=2), '"d_model"'),
        "dice_config ffn and layers at their maxima": (with_config(ffn=65536, layers=1000),
                                                       "more than the 268435456"),
        "dice_config head_widths 10^6": (with_config(d_model=65536, heads=2,
                                                     head_widths=[1000000, 1000000]),
                                         "more than the 268435456"),
        "dice_config T_f 10^6": (with_config(T_f=1000000), '"T_f"'),
        "dice_config that is not an object": (safetensors_io.serialize(
            tensors, {**meta, "dice_config": "[1]"}), "must be a JSON object"),
        "no format": (safetensors_io.serialize(
            tensors, {k: v for k, v in meta.items() if k != "format"}), '"format" is missing'),
    }
    refuse_conversions(checks, W, safetensors_cases, "to-torch", ".safetensors", ".pt",
                       "safetensors")
    checks.finish()


def test_crafted_pt_files_are_refused_in_one_line_naming_the_file(h, W, checks):
    check = checks.check
    good_pt_bytes = h.good_pt_bytes
    good = torch.load(io.BytesIO(good_pt_bytes), weights_only=True)
    state = good["state_dict"]
    config_text = good["dice_config"]
    big_name = sorted(state)[0]
    huge = dict(state)
    huge[big_name] = torch.zeros(1).expand(1 << 40)  # 2^40 values over a 4-byte storage

    def pt(**changes):
        blob = {"format": "dice-torch-v1", "dice_config": config_text, "state_dict": state}
        blob.update(changes)
        return torch_bytes({k: v for k, v in blob.items() if v is not None})

    j = json.loads(config_text)
    j.update(d_model=65536, heads=2)

    def grow_storage(name, content):  # the pickle claims 10^6 floats for a 4-byte record
        if name.endswith("data.pkl"):
            content = content.replace(b"cpuq\x06K\x01t", b"cpuq\x06J\x40\x42\x0f\x00t")
        return content

    storage_lie = rezip(torch_bytes({"a": torch.zeros(1)}), edit=grow_storage)
    check(b"J\x40\x42\x0f\x00" in zipfile.ZipFile(io.BytesIO(storage_lie)).read(
        "archive/data.pkl"), "the crafted storage-size pickle was edited as intended")

    class Net(torch.nn.Module):
        def forward(self, x):
            return x + 1

    script = io.BytesIO()
    torch.jit.save(torch.jit.script(Net()), script)
    pt_cases = {
        "an empty file": (b"", "not a torch.save zip"),
        "garbage bytes": (bytes(range(256)) * 8, "not a torch.save zip"),
        "a truncated zip": (good_pt_bytes[:100], "zip"),
        "a zip cut in half": (good_pt_bytes[:len(good_pt_bytes) // 2], "zip"),
        "a pickle of a list": (torch_bytes([1, 2, 3]), "not a dice torch file"),
        "a pickle of a string": (torch_bytes("dice-torch-v1"), "not a dice torch file"),
        "a dict without state_dict": (pt(state_dict=None), 'lacks "state_dict"'),
        "a dict without dice_config": (pt(dice_config=None), 'lacks "dice_config"'),
        "dice_config that is not a string": (pt(dice_config={"d_model": 1}), "must be a string"),
        "state_dict a list": (pt(state_dict=[1, 2]), "must be a dict of tensors"),
        "state_dict values that are ints": (pt(state_dict={k: 1 for k in state}),
                                            "is not a tensor"),
        "state_dict values that are strings": (pt(state_dict={k: "x" for k in state}),
                                               "is not a tensor"),
        "an int64 tensor": (pt(state_dict={**state, big_name: state[big_name].long()}),
                            "dtype int64"),
        "a float64 tensor": (pt(state_dict={**state, big_name: state[big_name].double()}),
                             "dtype float64"),
        "a 2^40-value tensor over a 4-byte storage": (pt(state_dict=huge), "has shape"),
        "a missing tensor": (pt(state_dict={k: v for k, v in state.items() if k != big_name}),
                             "is missing"),
        "dice_config d_model 65536": (pt(dice_config=json.dumps(j)), '"d_model"'),
        "a storage larger than its zip record": (storage_lie, "zip record holds 4"),
        "a compressed archive": (rezip(good_pt_bytes, zipfile.ZIP_DEFLATED), "compressed"),
        "the legacy (non-zip) format": (torch_bytes({"a": 1},
                                                    _use_new_zipfile_serialization=False),
                                        "not a torch.save zip"),
        "a TorchScript archive": (script.getvalue(), "TorchScript"),
        "a float (unsupported by the weights-only unpickler)": (torch_bytes(1.5), "weights_only"),
    }
    refuse_conversions(checks, W, pt_cases, "to-dice", ".pt", ".safetensors", ".pt")
    check(not os.path.exists(h.marker), "no crafted file ran a command (no MARKER)")
    checks.finish()


def test_param_count_equals_the_tensor_values_dicenet_allocates(checks):
    check = checks.check
    tiny_config = ModelConfig.tiny()
    for c in (tiny_config, ModelConfig.paper(), tiny_config.copy(use_map=True, scorer_offsets=True),
              tiny_config.copy(scorer_design="residual", layers=0, enc_temporal_layers=3)):
        allocated = sum(v.numel() for v in DiceNet(c).state_dict().values())
        check(c.param_count() == allocated,
              f"param_count {c.param_count()} = DiceNet's {allocated} tensor values "
              f"({c.name}, {c.scorer_design}, map {c.use_map})")
    check(files.MAX_SAFETENSORS_BYTES == 4 << 30, "the safetensors limit is the C++ one (4 GiB)")
    checks.finish()


def test_dice_counts_the_same_parameters_and_refuses_them(dice, W, checks):
    """The C++ reader counts the same parameters and refuses at the same limit."""
    check = checks.check
    tiny_config = ModelConfig.tiny()
    big = W("big_config.json")
    for c in (tiny_config.copy(d_model=65536, heads=2),
              tiny_config.copy(use_map=True, scorer_offsets=True, enc_ffn=65536,
                               enc_temporal_layers=300),
              tiny_config.copy(scorer_design="residual", scorer_ffn=65536, scorer_d=4096,
                               layers=7, T_f=1000)):
        with open(big, "w") as f:
            f.write(c.to_json_text())
        code, out, err = run([dice, "model", "init", "--config", big, "--out",
                              W("big.safetensors")])
        check(code == 1 and f"asks for {c.param_count()} parameters" in err,
              f"dice counts the same {c.param_count()} parameters and refuses them: "
              f"{err.strip()[:160]}")
    checks.finish()
