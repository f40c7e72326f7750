"""Reading and writing files with the C++ rules (core/base/common.cpp, docs/limits.md).

Reading: regular files only, the kind checked with stat before the file is opened (so a FIFO
never blocks and /dev/zero is never read), a byte limit per reader checked before and while
reading. Writing (`write_atomic`): a regular file (or a new one) is written to a temporary file
in the same folder, fsynced and renamed over it; a symbolic link is followed and its target
replaced the same way, the link itself kept; a character device (/dev/null) is written
directly; a FIFO is written only when a reader has it open; anything else is refused. An
output that is one of the inputs (`refuse_same`) is refused before anything is read.
Every refusal is a `FileError`, one line starting with the path.
"""
import errno
import fcntl
import hashlib
import itertools
import os
import stat

# The readers' byte limits (docs/limits.md; C++: kMaxSafetensorsBytes, kMaxConfigFileBytes, …).
MAX_SAFETENSORS_BYTES = 4 << 30
MAX_TORCH_FILE_BYTES = 4 << 30  # .pt weights and training checkpoints: the same tensors
MAX_CONFIG_BYTES = 1 << 20
MAX_SCENE_BYTES = 256 << 20
MAX_ETH_UCY_BYTES = 256 << 20

NAME_MAX = 255  # bytes in one path component (Linux)

_temp_sequence = itertools.count()


class FileError(ValueError):
    """A file that cannot be read or written; the message starts with its path."""


def _kind(mode):
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a plain file"


def _why(e):
    return e.strerror or str(e).splitlines()[0]


def read_regular(path, max_bytes):
    """The bytes of the regular file PATH (a bytearray), at most max_bytes of them."""
    if not path:
        raise FileError("cannot read a file with an empty path")

    def refuse_kind(mode):
        if stat.S_ISDIR(mode):
            raise FileError(f"{path}: is a directory, expected a file")
        if not stat.S_ISREG(mode):
            raise FileError(f"{path}: is not a regular file ({_kind(mode)}); dice reads regular "
                            "files only")

    def too_large(size):
        raise FileError(f"{path}: is {size} bytes, more than this reader's limit of {max_bytes} "
                        "bytes (docs/limits.md)")

    try:
        info = os.stat(path)  # never blocks, even on a FIFO
    except OSError as e:
        raise FileError(f"{path}: cannot open ({_why(e)})") from None
    refuse_kind(info.st_mode)
    if info.st_size > max_bytes:
        too_large(info.st_size)
    # O_NONBLOCK: should the path be swapped for a FIFO after the stat, open still returns.
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
    except OSError as e:
        raise FileError(f"{path}: cannot open ({_why(e)})") from None
    try:
        opened = os.fstat(fd)
        refuse_kind(opened.st_mode)
        # One buffer of the size the file has, plus a byte to notice that it grew; grown (never
        # past max_bytes + 1) only for a file that did.
        data = bytearray(min(opened.st_size, max_bytes) + 1)
        have = 0
        while True:
            if have == len(data):
                if have > max_bytes:
                    break
                data.extend(bytes(min(max_bytes + 1, have + (1 << 20)) - have))
            with memoryview(data) as view, view[have:have + (1 << 30)] as window:
                try:
                    n = os.readv(fd, [window])
                except InterruptedError:
                    continue
            if n == 0:
                break
            have += n
    except OSError as e:
        raise FileError(f"{path}: read failed ({_why(e)})") from None
    finally:
        os.close(fd)
    if have > max_bytes:
        too_large(have)
    del data[have:]
    return data


def read_text(path, max_bytes, errors="strict"):
    data = read_regular(path, max_bytes)
    try:
        return data.decode("utf-8", errors=errors)
    except UnicodeDecodeError as e:
        raise FileError(f"{path}: is not UTF-8 text (byte {e.start})") from None


def same_file(a, b):
    """Whether paths a and b name one file: the same inode (through symbolic and hard links)
    when both exist, the same resolved path otherwise."""
    try:
        sa, sb = os.stat(a), os.stat(b)
        return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def refuse_same(output, inputs, output_name="output"):
    """FileError when `output` is one of `inputs` ([(name, path)]); call before reading."""
    for name, path in inputs:
        if path and output and same_file(output, path):
            raise FileError(f"{output}: the {output_name} is the same file as the {name} "
                            f"({path}); writing it would destroy the input — pass another path")


# ---------------------------------------------------------------- writing

def _temp_name(target):
    """TARGET.tmp.PID.N in TARGET's folder; a name that would pass 255 bytes becomes
    .dice-HASH.tmp.PID.N, HASH the first 32 hex digits of SHA-256 of TARGET's name."""
    folder, base = os.path.split(target)
    suffix = f".tmp.{os.getpid()}.{next(_temp_sequence)}"
    if len(os.fsencode(base + suffix)) > NAME_MAX:
        base = _short_prefix(base)
    return os.path.join(folder, base + suffix)


def _short_prefix(base):
    return ".dice-" + hashlib.sha256(os.fsencode(base)).hexdigest()[:32]


def _remove_stale_temps(target):
    """Removes TARGET's temporaries whose writer process no longer exists (SIGKILL, power loss)."""
    folder, base = os.path.split(target)
    prefixes = [p + ".tmp." for p in (base, _short_prefix(base))]
    try:
        names = os.listdir(folder or ".")
    except OSError:
        return
    for name in names:
        prefix = next((p for p in prefixes if name.startswith(p)), None)
        if prefix is None:
            continue
        pid_text = name[len(prefix):].split(".", 1)[0]
        if not pid_text.isdigit() or len(pid_text) > 9 or int(pid_text) == os.getpid():
            continue
        try:
            os.kill(int(pid_text), 0)
        except ProcessLookupError:
            try:
                os.unlink(os.path.join(folder, name))
            except OSError:
                pass
        except OSError:
            pass


def _write_all(fd, data):
    view = memoryview(data)
    while view:
        try:
            n = os.write(fd, view[:1 << 24])
        except InterruptedError:
            continue
        view = view[n:]


def _write_through(path, shown, data, flags):
    """Write to an existing character device or FIFO in place: no temporary, no rename."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC | os.O_NOCTTY | flags)
    except OSError as e:
        if e.errno == errno.ENXIO and flags & os.O_NONBLOCK:
            raise FileError(f"{shown}: a FIFO with no reader") from None
        raise FileError(f"{shown}: cannot open for writing ({_why(e)})") from None
    try:
        if flags & os.O_NONBLOCK:  # the reader is there: block while it drains the pipe
            fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        _write_all(fd, data)
    except OSError as e:
        raise FileError(f"{shown}: write failed ({_why(e)})") from None
    finally:
        os.close(fd)


def write_atomic(path, data):
    """Write DATA to PATH so that a reader never sees half a file (docs/limits.md, Outputs)."""
    if not path:
        raise FileError("cannot write a file with an empty path")
    target = path
    try:
        if stat.S_ISLNK(os.lstat(path).st_mode):
            target = os.path.realpath(path)
        info = os.stat(path)
    except FileNotFoundError:
        info = None  # nothing there yet, or a link to a path that does not exist yet
    except OSError as e:
        raise FileError(f"{path}: cannot write ({_why(e)})") from None
    shown = path if target == path else f"{path} (→ {target})"
    if info is not None and not stat.S_ISREG(info.st_mode):
        if stat.S_ISCHR(info.st_mode):
            return _write_through(target, shown, data, 0)
        if stat.S_ISFIFO(info.st_mode):
            return _write_through(target, shown, data, os.O_NONBLOCK)
        if stat.S_ISDIR(info.st_mode):
            raise FileError(f"{shown}: is a directory, expected a file")
        raise FileError(f"{shown}: is {_kind(info.st_mode)}; dice writes regular files, "
                        "character devices (/dev/null) and FIFOs only")
    _remove_stale_temps(target)
    tmp = _temp_name(target)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
    except OSError as e:
        raise FileError(f"{shown}: cannot open for writing ({_why(e)})") from None
    try:
        try:
            _write_all(fd, data)
            if info is not None:
                os.fchmod(fd, stat.S_IMODE(info.st_mode))  # keep the replaced file's mode
            # Without the fsync, a power loss after the rename can leave an empty file.
            os.fsync(fd)
        finally:
            os.close(fd)
        os.rename(tmp, target)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError):
            raise FileError(f"{shown}: write failed ({_why(e)})") from None
        raise
    # The rename is durable only once the folder is; a failure here loses nothing.
    try:
        dir_fd = os.open(os.path.dirname(target) or ".", os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)
