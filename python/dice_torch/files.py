"""Reading and writing files with the C++ rules (core/base/common.cpp, docs/limits.md).

Reading: regular files only, the kind checked with stat before the file is opened (so a FIFO
never blocks and /dev/zero is never read), a byte limit per reader checked before and while
reading. Writing (`write_atomic`): a regular file (or a new one) is written to a temporary file
in the same folder, fsynced and renamed over it; a symbolic link is followed and its target
replaced the same way, the link itself kept; a character device (/dev/null), a descriptor
(/dev/stdout, /proc/PID/fd/N) and a FIFO with a reader are written through; a FIFO without a
reader, a directory, a socket or a block device is refused. An output that is one of the
inputs (`refuse_same`) is refused before anything is read.
Every refusal is a `FileError`, one line starting with the path.
"""
import errno
import fcntl
import hashlib
import itertools
import os
import stat
import sys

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
# As core/base/common.cpp (resolve_output, temp_prefix, write_through), so both sides write,
# name temporaries and refuse alike.

def _temp_prefix(name):
    """NAME.tmp., or where NAME with its PID.N tail could pass the 255 bytes of a file name,
    .HASH.tmp. (HASH: the first 24 hex digits of the SHA-256 of NAME)."""
    if len(os.fsencode(name)) + 48 <= NAME_MAX:
        return name + ".tmp."
    return "." + hashlib.sha256(os.fsencode(name)).hexdigest()[:24] + ".tmp."


def _remove_stale_temps(folder, prefix):
    """Removes PREFIX PID.N files in FOLDER whose writer process no longer exists (SIGKILL,
    power loss)."""
    try:
        names = os.listdir(folder)
    except OSError:
        return
    for name in names:
        if not name.startswith(prefix):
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


def _names_a_descriptor(path):
    """/dev/stdout, /dev/fd/N and /proc/PID/fd/N name an open descriptor, not a place: their
    link text ("pipe:[123]", or the file the shell opened) is no path to rename over."""
    return path.startswith(("/proc/", "/dev/fd/")) or path in ("/dev/stdout", "/dev/stderr")


def _own_descriptor(path):
    if path == "/dev/stdout":
        return 1
    if path == "/dev/stderr":
        return 2
    for prefix in ("/dev/fd/", "/proc/self/fd/", f"/proc/{os.getpid()}/fd/"):
        digits = path[len(prefix):]
        if path.startswith(prefix) and digits.isdigit() and len(digits) <= 6:
            return int(digits)
    return -1


def _refuse_kind(path, mode):
    raise FileError(f"{path}: is {_kind(mode)}, expected a regular file, a character device or "
                    "a FIFO")


def _resolve_output(path):
    """(kind, path to write, st_mode or None): kind "descriptor", "regular", "new", "device"
    or "fifo". A chain of symbolic links is followed by hand, so a dangling link names the file
    to create and the link itself stays."""
    if _names_a_descriptor(path):
        try:
            info = os.stat(path)
        except OSError as e:
            raise FileError(f"{path}: cannot write ({_why(e)})") from None
        if stat.S_ISDIR(info.st_mode) or stat.S_ISSOCK(info.st_mode) or \
                stat.S_ISBLK(info.st_mode):
            _refuse_kind(path, info.st_mode)
        return "descriptor", path, info.st_mode
    target = path
    for _ in range(41):
        try:
            info = os.lstat(target)
        except FileNotFoundError:
            return "new", target, None
        except OSError as e:
            raise FileError(f"{path}: cannot write ({_why(e)})") from None
        if not stat.S_ISLNK(info.st_mode):
            if stat.S_ISREG(info.st_mode):
                return "regular", target, info.st_mode
            if stat.S_ISCHR(info.st_mode):
                return "device", target, info.st_mode
            if stat.S_ISFIFO(info.st_mode):
                return "fifo", target, info.st_mode
            _refuse_kind(path, info.st_mode)
        try:
            link = os.readlink(target)
        except OSError as e:
            raise FileError(f"{path}: cannot read the link ({_why(e)})") from None
        target = link if os.path.isabs(link) else os.path.join(os.path.dirname(target), link)
    raise FileError(f"{path}: too many levels of symbolic links")


def _write_through(path, kind, mode, data):
    """A character device, a FIFO or a descriptor: written in place, no temporary, no rename."""
    if kind == "descriptor":
        fd = _own_descriptor(path)
        if fd >= 0:  # ours: the bytes land at its offset, after what was printed before
            for stream in (sys.stdout, sys.stderr):
                if stream is not None:
                    stream.flush()
            try:
                return _write_all(fd, data)
            except OSError as e:
                raise FileError(f"{path}: write failed ({_why(e)})") from None
    fifo = kind == "fifo" or (kind == "descriptor" and stat.S_ISFIFO(mode))
    flags = os.O_WRONLY | os.O_CLOEXEC | os.O_NOCTTY
    if kind == "descriptor" and stat.S_ISREG(mode):
        flags |= os.O_TRUNC  # another process's descriptor onto a file starts it over
    if fifo:
        flags |= os.O_NONBLOCK  # no reader: ENXIO at once instead of blocking forever
    try:
        fd = os.open(path, flags)
    except OSError as e:
        if e.errno == errno.ENXIO and fifo:
            raise FileError(f"{path}: is a FIFO with no reader; start the reader first") \
                from None
        raise FileError(f"{path}: cannot open for writing ({_why(e)})") from None
    try:
        if fifo:  # the reader is there: a full pipe now waits for it rather than failing
            fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        _write_all(fd, data)
    except OSError as e:
        raise FileError(f"{path}: write failed ({_why(e)})") from None
    finally:
        os.close(fd)


def open_append(path, what="file"):
    """A descriptor that appends to PATH (a log): links followed, a character device written
    through, a FIFO only with a reader, any other kind that is not a regular file refused."""
    if not path:
        raise FileError("cannot write a file with an empty path")
    kind, target, _ = _resolve_output(path)
    flags = os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC | os.O_NOCTTY
    if kind == "fifo":
        flags |= os.O_NONBLOCK
    try:
        fd = os.open(path if kind == "descriptor" else target, flags, 0o666)
    except OSError as e:
        if e.errno == errno.ENXIO:
            raise FileError(f"{path}: is a FIFO with no reader; start the reader first") \
                from None
        raise FileError(f"{path}: cannot open the {what} for appending ({_why(e)})") from None
    if kind == "fifo":
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
    return fd


def append(fd, path, data, what="file"):
    try:
        _write_all(fd, data)
    except OSError as e:
        raise FileError(f"{path}: cannot append to the {what} ({_why(e)})") from None


def write_atomic(path, data):
    """Write DATA to PATH so that a reader never sees half a file (docs/limits.md, Outputs)."""
    if not path:
        raise FileError("cannot write a file with an empty path")
    kind, target, mode = _resolve_output(path)
    if kind not in ("regular", "new"):
        return _write_through(path if kind == "descriptor" else target, kind, mode, data)
    shown = path if target == path else f"{path} (→ {target})"
    folder, name = os.path.split(target)
    prefix = _temp_prefix(name)
    _remove_stale_temps(folder or ".", prefix)
    tmp = os.path.join(folder, f"{prefix}{os.getpid()}.{next(_temp_sequence)}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
    except OSError as e:
        raise FileError(f"{shown}: cannot open for writing ({_why(e)})") from None
    try:
        try:
            _write_all(fd, data)
            if mode is not None:
                os.fchmod(fd, stat.S_IMODE(mode))  # a replaced file keeps its permissions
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
        dir_fd = os.open(folder or ".", os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


class FileLock:
    """An exclusive lock on PATH held while the object lives (core/base/common.cpp FileLock):
    flock(LOCK_EX | LOCK_NB) on PATH (created if missing, links followed; it must be a regular
    file), the holder's PID written into it. A second holder is refused with one line:
    "WHAT is in use by another process (PID N), which holds PATH; wait for it to finish or
    choose another path"."""

    def __init__(self, path, what):
        kind, target, _ = _resolve_output(path)
        if kind not in ("regular", "new"):
            raise FileError(f"{path}: the lock file must be a regular file")
        try:
            self.fd = os.open(target, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOCTTY,
                              0o644)
        except OSError as e:
            raise FileError(f"{path}: cannot open the lock file ({_why(e)})") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = b""
            try:
                holder = os.pread(self.fd, 31, 0)
            except OSError:
                pass
            os.close(self.fd)
            self.fd = -1
            digits = holder.decode("ascii", "replace")
            pid = digits[:len(digits) - len(digits.lstrip("0123456789"))]
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise FileError(f"{what} is in use by another process"
                                + (f" (PID {pid})" if pid else "")
                                + f", which holds {path}; wait for it to finish or choose "
                                "another path") from None
            raise FileError(f"{path}: cannot lock ({_why(e)})") from None
        try:
            os.ftruncate(self.fd, 0)
            os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:
            pass

    def release(self):
        if self.fd >= 0:
            os.close(self.fd)  # closing drops the lock
            self.fd = -1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()

    def __del__(self):
        self.release()
