#include "core/base/common.h"

#include <atomic>
#include <cerrno>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <dirent.h>
#include <fcntl.h>
#include <filesystem>
#if defined(__GLIBC__)
#include <malloc.h>
#endif
#include <mutex>
#include <set>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

namespace dice {

void keep_freed_memory() {
#if defined(__GLIBC__)
  // Blocks below 64 MiB come from the heap (not a fresh mmap each), and up to 256 MiB of free
  // heap stays mapped.
  mallopt(M_MMAP_THRESHOLD, 64 << 20);
  mallopt(M_TRIM_THRESHOLD, 256 << 20);
#endif
}

namespace {

// Length of the UTF-8 sequence starting at text[i], or 0 when it is not a valid one.
size_t utf8_sequence_length(std::string_view text, size_t i) {
  const auto byte = [&](size_t k) { return static_cast<unsigned char>(text[k]); };
  const unsigned char lead = byte(i);
  size_t length = 0;
  uint32_t min_code = 0;
  if (lead >= 0xC2 && lead <= 0xDF) length = 2, min_code = 0x80;
  else if (lead >= 0xE0 && lead <= 0xEF) length = 3, min_code = 0x800;
  else if (lead >= 0xF0 && lead <= 0xF4) length = 4, min_code = 0x10000;
  else return 0;
  if (i + length > text.size()) return 0;
  uint32_t code = lead & (0x7F >> length);
  for (size_t k = 1; k < length; ++k) {
    if ((byte(i + k) & 0xC0) != 0x80) return 0;
    code = (code << 6) | (byte(i + k) & 0x3F);
  }
  if (code < min_code || code > 0x10FFFF || (code >= 0xD800 && code <= 0xDFFF)) return 0;
  return length;
}

}  // namespace

std::string printable(std::string_view text, size_t max_bytes) {
  std::string out;
  out.reserve(std::min(text.size(), max_bytes) + 24);
  size_t i = 0;
  while (i < text.size()) {
    const unsigned char c = static_cast<unsigned char>(text[i]);
    std::string piece;
    size_t consumed = 1;
    if (c == '\n') piece = "\\n";
    else if (c == '\r') piece = "\\r";
    else if (c == '\t') piece = "\\t";
    else if (c < 0x20 || c == 0x7F) {
      char hex[8];
      std::snprintf(hex, sizeof hex, "\\x%02x", c);
      piece = hex;
    } else if (c < 0x80) {
      piece = std::string(1, static_cast<char>(c));
    } else if (const size_t n = utf8_sequence_length(text, i)) {
      piece = std::string(text.substr(i, n));
      consumed = n;
    } else {
      char hex[8];
      std::snprintf(hex, sizeof hex, "\\x%02x", c);
      piece = hex;
    }
    if (out.size() + piece.size() > max_bytes) {
      out += "... (" + std::to_string(text.size() - i) + " more bytes)";
      return out;
    }
    out += piece;
    i += consumed;
  }
  return out;
}

std::string path_to_json(std::string_view bytes) {
  std::string out;
  out.reserve(bytes.size());
  size_t i = 0;
  while (i < bytes.size()) {
    const unsigned char c = static_cast<unsigned char>(bytes[i]);
    if (c == '\\') {
      out += "\\\\";
      ++i;
    } else if (c < 0x80) {
      out += static_cast<char>(c);
      ++i;
    } else if (const size_t n = utf8_sequence_length(bytes, i)) {
      out.append(bytes.substr(i, n));
      i += n;
    } else {
      char hex[8];
      std::snprintf(hex, sizeof hex, "\\x%02x", c);
      out += hex;
      ++i;
    }
  }
  return out;
}

std::string path_from_json(std::string_view text, const std::string& where) {
  std::string out;
  out.reserve(text.size());
  const auto hex = [](char h) -> int {
    if (h >= '0' && h <= '9') return h - '0';
    if (h >= 'a' && h <= 'f') return h - 'a' + 10;
    return -1;
  };
  for (size_t i = 0; i < text.size(); ++i) {
    if (text[i] != '\\') {
      out += text[i];
      continue;
    }
    if (i + 1 < text.size() && text[i + 1] == '\\') {
      out += '\\';
      ++i;
    } else if (i + 3 < text.size() && text[i + 1] == 'x' && hex(text[i + 2]) >= 0 &&
               hex(text[i + 3]) >= 0) {
      out += static_cast<char>(hex(text[i + 2]) * 16 + hex(text[i + 3]));
      i += 3;
    } else {
      fail(where + ": a path's backslash must start \\\\ or \\xNN (docs/limits.md, \"Paths\"), found \"" +
           printable(text.substr(i, 4), 20) + "\"");
    }
  }
  return out;
}

// ---- Notices -----------------------------------------------------------------------------

namespace {
void print_notice(const std::string& text) { std::fprintf(stderr, "note: %s\n", text.c_str()); }
std::atomic<NoticeHandler> g_notice_handler{print_notice};
std::mutex g_notice_mutex;
}  // namespace

void set_notice_handler(NoticeHandler handler) {
  g_notice_handler = handler ? handler : print_notice;
}

void notice(const std::string& text) {
  static std::set<std::string> posted;
  const std::string line = printable(text, kMaxErrorBytes);
  {
    std::lock_guard<std::mutex> lock(g_notice_mutex);
    if (!posted.insert(line).second) return;
  }
  g_notice_handler.load()(line);
}

// ---- Atomic writes ----------------------------------------------------------------------

namespace {

// Temporary files being written right now, so a SIGINT/SIGTERM/SIGHUP can remove them. Plain
// char arrays and atomics: the handler may only make async-signal-safe calls.
constexpr int kTempSlots = 16;
char g_temp_paths[kTempSlots][4096];
std::atomic<bool> g_temp_reserved[kTempSlots];
std::atomic<bool> g_temp_active[kTempSlots];
std::atomic<bool> g_handlers_installed{false};
std::atomic<unsigned> g_temp_sequence{0};

extern "C" void remove_temps_and_reraise(int signal_number) {
  for (int s = 0; s < kTempSlots; ++s)
    if (g_temp_active[s].load()) ::unlink(g_temp_paths[s]);
  std::signal(signal_number, SIG_DFL);
  std::raise(signal_number);
}

void install_signal_handlers_once() {
  if (g_handlers_installed.exchange(true)) return;
  for (int signal_number : {SIGINT, SIGTERM, SIGHUP}) {
    struct sigaction current {};
    // A program that handles the signal itself (the viewer, a host application) keeps its own.
    if (sigaction(signal_number, nullptr, &current) == 0 && current.sa_handler == SIG_DFL) {
      struct sigaction ours {};
      ours.sa_handler = remove_temps_and_reraise;
      sigemptyset(&ours.sa_mask);
      sigaction(signal_number, &ours, nullptr);
    }
  }
}

// A slot of g_temp_paths for `path`, or -1 when all are taken (the file is then still removed
// on every ordinary failure, only not on a signal).
int register_temp(const std::string& path) {
  if (path.size() >= sizeof g_temp_paths[0]) return -1;
  for (int s = 0; s < kTempSlots; ++s) {
    bool expected = false;
    if (g_temp_reserved[s].compare_exchange_strong(expected, true)) {
      // The handler reads only active slots, and a slot turns active after its path is set.
      std::memcpy(g_temp_paths[s], path.c_str(), path.size() + 1);
      g_temp_active[s] = true;
      return s;
    }
  }
  return -1;
}

void release_temp(int slot) {
  if (slot < 0) return;
  g_temp_active[slot] = false;
  g_temp_reserved[slot] = false;
}

// The name every temporary for `target` starts with: TARGET.tmp., or, where that name and its
// PID.N[.EXT] tail would pass the 255 bytes a file name may have, a short name made from a hash
// of the target's name (the temporary is in the same folder either way).
std::string temp_prefix(const std::string& target_name) {
  if (target_name.size() + 48 <= 255) return target_name + ".tmp.";
  return "." + sha256_hex(target_name).substr(0, 24) + ".tmp.";
}

// Removes PREFIX PID.N files in `folder` whose writer process no longer exists.
void remove_stale_temps(const std::filesystem::path& folder, const std::string& prefix) {
  DIR* dir = ::opendir(folder.c_str());
  if (!dir) return;
  while (const dirent* entry = ::readdir(dir)) {
    const std::string name = entry->d_name;
    if (name.rfind(prefix, 0) != 0) continue;
    const std::string rest = name.substr(prefix.size());
    const size_t dot = rest.find('.');
    const std::string pid_text = rest.substr(0, dot);
    if (pid_text.empty() || pid_text.size() > 9 ||
        pid_text.find_first_not_of("0123456789") != std::string::npos)
      continue;
    const pid_t pid = static_cast<pid_t>(std::stol(pid_text));
    if (pid == ::getpid()) continue;  // another thread of ours may be writing it
    if (::kill(pid, 0) == -1 && errno == ESRCH) ::unlink((folder / name).c_str());
  }
  ::closedir(dir);
}

const char* kind_of(mode_t mode) {
  return S_ISDIR(mode)    ? "a directory"
         : S_ISFIFO(mode) ? "a FIFO"
         : S_ISCHR(mode)  ? "a character device"
         : S_ISBLK(mode)  ? "a block device"
         : S_ISSOCK(mode) ? "a socket"
                          : "not a plain file";
}

// Writes all of `bytes` to an open descriptor; errno tells why when it returns false.
bool write_all(int fd, const std::string& bytes) {
  size_t written = 0;
  while (written < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + written, bytes.size() - written);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) return false;
    if (n == 0) {
      errno = EIO;
      return false;
    }
    written += static_cast<size_t>(n);
  }
  return true;
}

}  // namespace

OutputTarget resolve_output(const std::string& path) {
  if (path.empty()) fail("cannot write a file with an empty path");
  OutputTarget target;
  // /dev/stdout, /dev/fd/N and /proc/PID/fd/N name an open descriptor, not a place: their link
  // text ("pipe:[123]", or the file the shell opened, perhaps for appending) is no path to
  // rename over. They are written through, whatever they lead to.
  const auto names_a_descriptor = [](const std::string& p) {
    return p.rfind("/proc/", 0) == 0 || p.rfind("/dev/fd/", 0) == 0 || p == "/dev/stdout" ||
           p == "/dev/stderr";
  };
  if (names_a_descriptor(path)) {
    struct stat opened {};
    if (::stat(path.c_str(), &opened) != 0)
      fail(path + ": cannot write (" + std::strerror(errno) + ")");
    if (S_ISDIR(opened.st_mode) || S_ISSOCK(opened.st_mode) || S_ISBLK(opened.st_mode))
      fail(path + ": is " + kind_of(opened.st_mode) +
           ", expected a regular file, a character device or a FIFO");
    target.path = path;
    target.kind = OutputTarget::Kind::descriptor;
    target.mode = opened.st_mode;
    return target;
  }
  target.path = path;
  // Follow the chain of links by hand: a dangling link names the file to create, and the link
  // itself stays (rename over the link would replace it with a regular file).
  for (int hops = 0;; ++hops) {
    struct stat link {};
    if (::lstat(target.path.c_str(), &link) != 0) {
      if (errno != ENOENT) fail(path + ": cannot write (" + std::strerror(errno) + ")");
      target.kind = OutputTarget::Kind::new_file;
      return target;
    }
    if (!S_ISLNK(link.st_mode)) {
      if (S_ISREG(link.st_mode)) {
        target.kind = OutputTarget::Kind::regular;
        target.mode = link.st_mode & 07777;
      } else if (S_ISCHR(link.st_mode)) {
        target.kind = OutputTarget::Kind::character_device;
      } else if (S_ISFIFO(link.st_mode)) {
        target.kind = OutputTarget::Kind::fifo;
      } else {
        fail(path + ": is " + kind_of(link.st_mode) +
             ", expected a regular file, a character device or a FIFO");
      }
      return target;
    }
    if (hops >= 40) fail(path + ": too many levels of symbolic links");
    std::error_code ec;
    const std::filesystem::path next = std::filesystem::read_symlink(target.path, ec);
    if (ec) fail(path + ": cannot read the link (" + ec.message() + ")");
    target.path = next.is_absolute()
                      ? next.string()
                      : (std::filesystem::path(target.path).parent_path() / next).string();
  }
}

TemporaryOutput::TemporaryOutput(const std::string& path, const std::string& extension)
    : TemporaryOutput(resolve_output(path), extension) {}

TemporaryOutput::TemporaryOutput(OutputTarget target, const std::string& extension)
    : target_(std::move(target)) {
  install_signal_handlers_once();
  const bool beside = target_.renamed_into_place();
  const std::filesystem::path file(target_.path);
  // A device's folder (/dev) is no place for a temporary: those go to the system's.
  if (beside) {
    folder_ = file.has_parent_path() ? file.parent_path() : std::filesystem::path(".");
  } else {
    const char* tmpdir = std::getenv("TMPDIR");
    folder_ = tmpdir && *tmpdir ? tmpdir : "/tmp";
  }
  const std::string prefix = temp_prefix(file.filename().string());
  if (beside) remove_stale_temps(folder_, prefix);
  path_ = (folder_ / (prefix + std::to_string(::getpid()) + "." +
                      std::to_string(g_temp_sequence.fetch_add(1)) + extension))
              .string();
  slot_ = register_temp(path_);
}

TemporaryOutput::~TemporaryOutput() {
  if (!published_) ::unlink(path_.c_str());
  release_temp(slot_);
}

void TemporaryOutput::publish() {
  const std::string& shown = target_.path;
  const auto give_up = [&](const std::string& what, int error) {
    ::unlink(path_.c_str());
    published_ = true;  // nothing left to remove
    fail(shown + ": " + what + " (" + std::strerror(error) + ")");
  };
  if (target_.renamed_into_place()) {
    const int fd = ::open(path_.c_str(), O_WRONLY | O_CLOEXEC);
    if (fd < 0) give_up("cannot reopen the temporary", errno);
    if (target_.kind == OutputTarget::Kind::regular && ::fchmod(fd, target_.mode) != 0) {
      const int e = errno;
      ::close(fd);
      give_up("cannot set permissions", e);
    }
    // Without the fsync, a power loss after the rename can leave an empty file under the name.
    if (::fsync(fd) != 0) {
      const int e = errno;
      ::close(fd);
      give_up("fsync failed", e);
    }
    ::close(fd);
    if (std::rename(path_.c_str(), target_.path.c_str()) != 0) give_up("cannot replace file", errno);
    published_ = true;
    // The rename itself is durable only once the folder is; a failure here loses nothing.
    const int dir_fd = ::open(folder_.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dir_fd >= 0) {
      ::fsync(dir_fd);
      ::close(dir_fd);
    }
    return;
  }
  // A device or a FIFO: the finished bytes go through it, the temporary goes.
  std::string bytes;
  try {
    bytes = read_file(path_, uint64_t(1) << 40);
  } catch (const Error&) {
    give_up("cannot read the temporary back", EIO);
  }
  ::unlink(path_.c_str());
  published_ = true;
  write_through(target_, bytes);
}

namespace {
// N when `path` names this process's descriptor N (/dev/stdout, /dev/fd/N, /proc/self/fd/N), or -1.
int own_descriptor(const std::string& path) {
  if (path == "/dev/stdout") return 1;
  if (path == "/dev/stderr") return 2;
  for (const std::string& prefix : {std::string("/dev/fd/"), std::string("/proc/self/fd/"),
                                    "/proc/" + std::to_string(::getpid()) + "/fd/"}) {
    if (path.rfind(prefix, 0) != 0) continue;
    const std::string digits = path.substr(prefix.size());
    if (digits.empty() || digits.size() > 6 ||
        digits.find_first_not_of("0123456789") != std::string::npos)
      return -1;
    return std::stoi(digits);
  }
  return -1;
}
}  // namespace

void write_through(const OutputTarget& target, const std::string& bytes) {
  if (target.kind == OutputTarget::Kind::descriptor) {
    // Our own descriptor: written through it, so the bytes land where its offset is (after what
    // was printed before, in a file opened for appending at its end), as a shell's echo does.
    if (const int fd = own_descriptor(target.path); fd >= 0) {
      std::fflush(nullptr);
      if (!write_all(fd, bytes)) fail(target.path + ": write failed (" + std::strerror(errno) + ")");
      return;
    }
  }
  const bool fifo = target.kind == OutputTarget::Kind::fifo ||
                    (target.kind == OutputTarget::Kind::descriptor && S_ISFIFO(target.mode));
  int flags = O_WRONLY | O_CLOEXEC | O_NOCTTY;
  // Another process's descriptor onto a regular file starts it over, as `> /proc/N/fd/1` does.
  if (target.kind == OutputTarget::Kind::descriptor && S_ISREG(target.mode)) flags |= O_TRUNC;
  // A FIFO with no reader would block the open forever; O_NONBLOCK makes it ENXIO instead.
  if (fifo) flags |= O_NONBLOCK;
  const int fd = ::open(target.path.c_str(), flags);
  if (fd < 0) {
    if (errno == ENXIO && fifo)
      fail(target.path + ": is a FIFO with no reader; start the reader first");
    fail(target.path + ": cannot open for writing (" + std::strerror(errno) + ")");
  }
  if (fifo) {
    // The reader is there: from here on a full pipe waits for it rather than failing.
    const int current = ::fcntl(fd, F_GETFL);
    if (current >= 0) ::fcntl(fd, F_SETFL, current & ~O_NONBLOCK);
  }
  if (!write_all(fd, bytes)) {
    const std::string why = std::strerror(errno);
    ::close(fd);
    fail(target.path + ": write failed (" + why + ")");
  }
  if (::close(fd) != 0) fail(target.path + ": write failed (" + std::strerror(errno) + ")");
}

void write_file_atomic(const std::string& path, const std::string& bytes) {
  OutputTarget target = resolve_output(path);
  if (!target.renamed_into_place()) {
    write_through(target, bytes);
    return;
  }
  TemporaryOutput temporary(std::move(target));
  const int fd = ::open(temporary.path().c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
  if (fd < 0) fail(path + ": cannot open for writing (" + std::strerror(errno) + ")");
  if (!write_all(fd, bytes)) {
    const std::string why = std::strerror(errno);
    ::close(fd);
    fail(path + ": write failed (" + why + ")");
  }
  if (::close(fd) != 0) fail(path + ": write failed (" + std::strerror(errno) + ")");
  temporary.publish();
}

FileLock::FileLock(const std::string& path, const std::string& what) {
  const OutputTarget target = resolve_output(path);
  if (!target.renamed_into_place()) fail(path + ": the lock file must be a regular file");
  fd_ = ::open(target.path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC | O_NOCTTY, 0644);
  if (fd_ < 0) fail(path + ": cannot open the lock file (" + std::strerror(errno) + ")");
  if (::flock(fd_, LOCK_EX | LOCK_NB) != 0) {
    const int error = errno;
    char holder[32] = {0};
    const ssize_t n = ::pread(fd_, holder, sizeof holder - 1, 0);
    std::string pid = n > 0 ? std::string(holder, static_cast<size_t>(n)) : std::string();
    pid = pid.substr(0, pid.find_first_not_of("0123456789"));
    ::close(fd_);
    fd_ = -1;
    if (error == EWOULDBLOCK)
      fail(what + " is in use by another process" + (pid.empty() ? "" : " (PID " + pid + ")") +
           ", which holds " + path + "; wait for it to finish or choose another path");
    fail(path + ": cannot lock (" + std::strerror(error) + ")");
  }
  const std::string pid = std::to_string(::getpid()) + "\n";
  if (::ftruncate(fd_, 0) == 0) {
    const ssize_t ignored = ::pwrite(fd_, pid.data(), pid.size(), 0);
    (void)ignored;
  }
}

FileLock::~FileLock() {
  if (fd_ >= 0) ::close(fd_);  // closing drops the lock
}

std::string read_file(const std::string& path, uint64_t max_bytes) {
  if (path.empty()) fail("cannot read a file with an empty path");
  struct stat info {};
  // stat() never blocks, even on a FIFO, so the kind of file is known before it is opened.
  if (::stat(path.c_str(), &info) != 0) fail(path + ": cannot open (" + std::strerror(errno) + ")");
  const auto refuse_kind = [&](const struct stat& s) {
    if (S_ISDIR(s.st_mode)) fail(path + ": is a directory, expected a file");
    if (!S_ISREG(s.st_mode))
      fail(path + ": is not a regular file (" + kind_of(s.st_mode) +
           "); dice reads regular files only");
  };
  refuse_kind(info);
  const auto too_large = [&](uint64_t size) {
    fail(path + ": is " + std::to_string(size) + " bytes, more than this reader's limit of " +
         std::to_string(max_bytes) + " bytes (docs/limits.md)");
  };
  if (static_cast<uint64_t>(info.st_size) > max_bytes) too_large(info.st_size);
  // O_NONBLOCK: should the path be swapped for a FIFO after the stat, open still returns.
  const int fd = ::open(path.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC | O_NOCTTY);
  if (fd < 0) fail(path + ": cannot open (" + std::strerror(errno) + ")");
  struct stat opened {};
  if (::fstat(fd, &opened) != 0) {
    ::close(fd);
    fail(path + ": cannot open (" + std::strerror(errno) + ")");
  }
  if (!S_ISREG(opened.st_mode)) ::close(fd);
  refuse_kind(opened);
  std::string bytes;
  bytes.resize(static_cast<size_t>(std::min<uint64_t>(opened.st_size, max_bytes)));
  size_t have = 0;
  for (;;) {
    if (have == bytes.size()) {
      // The file may have grown since the stat: read on, but never past the limit.
      if (have > max_bytes) break;
      bytes.resize(std::min<uint64_t>(max_bytes + 1, have + 65536));
      if (have == bytes.size()) break;
    }
    const ssize_t n = ::read(fd, &bytes[have], bytes.size() - have);
    if (n < 0 && (errno == EINTR || errno == EAGAIN)) continue;
    if (n < 0) {
      const std::string why = std::strerror(errno);
      ::close(fd);
      fail(path + ": read failed (" + why + ")");
    }
    if (n == 0) break;
    have += static_cast<size_t>(n);
  }
  ::close(fd);
  bytes.resize(have);
  if (have > max_bytes) too_large(have);
  return bytes;
}

// ---- SHA-256 (FIPS 180-4) ---------------------------------------------------------------

namespace {
constexpr uint32_t kRoundConstants[64] = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4,
    0xab1c5ed5, 0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe,
    0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f,
    0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7,
    0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc,
    0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b,
    0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116,
    0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
    0xc67178f2};

inline uint32_t rotr(uint32_t x, int n) { return (x >> n) | (x << (32 - n)); }
}  // namespace

Sha256::Sha256()
    : state_{0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab,
             0x5be0cd19},
      buffer_{} {}

void Sha256::block(const unsigned char* p) {
  uint32_t w[64];
  for (int i = 0; i < 16; ++i)
    w[i] = uint32_t(p[4 * i]) << 24 | uint32_t(p[4 * i + 1]) << 16 | uint32_t(p[4 * i + 2]) << 8 |
           uint32_t(p[4 * i + 3]);
  for (int i = 16; i < 64; ++i) {
    const uint32_t s0 = rotr(w[i - 15], 7) ^ rotr(w[i - 15], 18) ^ (w[i - 15] >> 3);
    const uint32_t s1 = rotr(w[i - 2], 17) ^ rotr(w[i - 2], 19) ^ (w[i - 2] >> 10);
    w[i] = w[i - 16] + s0 + w[i - 7] + s1;
  }
  uint32_t a = state_[0], b = state_[1], c = state_[2], d = state_[3];
  uint32_t e = state_[4], f = state_[5], g = state_[6], h = state_[7];
  for (int i = 0; i < 64; ++i) {
    const uint32_t t1 = h + (rotr(e, 6) ^ rotr(e, 11) ^ rotr(e, 25)) + ((e & f) ^ (~e & g)) +
                        kRoundConstants[i] + w[i];
    const uint32_t t2 = (rotr(a, 2) ^ rotr(a, 13) ^ rotr(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
    h = g, g = f, f = e, e = d + t1, d = c, c = b, b = a, a = t1 + t2;
  }
  state_[0] += a, state_[1] += b, state_[2] += c, state_[3] += d;
  state_[4] += e, state_[5] += f, state_[6] += g, state_[7] += h;
}

void Sha256::update(const void* data, size_t bytes) {
  if (bytes == 0) return;  // an empty buffer may be a null pointer, which memcpy must not get
  const auto* p = static_cast<const unsigned char*>(data);
  total_bytes_ += bytes;
  if (buffered_ > 0) {
    const size_t take = std::min(bytes, 64 - buffered_);
    std::memcpy(buffer_ + buffered_, p, take);
    buffered_ += take, p += take, bytes -= take;
    if (buffered_ < 64) return;
    block(buffer_);
    buffered_ = 0;
  }
  for (; bytes >= 64; p += 64, bytes -= 64) block(p);
  std::memcpy(buffer_, p, bytes);
  buffered_ = bytes;
}

std::string Sha256::hex_digest() {
  const uint64_t bit_length = total_bytes_ * 8;
  const unsigned char one = 0x80, zero = 0;
  update(&one, 1);
  while (buffered_ != 56) update(&zero, 1);
  unsigned char length[8];
  for (int i = 0; i < 8; ++i) length[i] = static_cast<unsigned char>(bit_length >> (56 - 8 * i));
  update(length, 8);
  std::string hex;
  char digits[9];
  for (uint32_t word : state_) {
    std::snprintf(digits, sizeof digits, "%08x", word);
    hex += digits;
  }
  return hex;
}

std::string sha256_hex(std::string_view bytes) {
  Sha256 hash;
  hash.update(bytes.data(), bytes.size());
  return hash.hex_digest();
}

}  // namespace dice
