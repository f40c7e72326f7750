// Shared types of the core library: row-major float matrices, 2-D points, the user-facing error,
// and the file I/O every reader and writer goes through.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace dice {

// Batches are row-major: one row per token (sample × time step), one column per feature.
using Mat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MatD = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MatMap = Eigen::Map<Mat>;
using CMatMap = Eigen::Map<const Mat>;
using Vec2 = Eigen::Vector2d;

// An error message is one line a terminal and a log can hold: at most this many bytes.
constexpr size_t kMaxErrorBytes = 1000;

// `text` made fit for a one-line message: control characters (newline included) written as
// escapes (\n, \t, \x01), invalid UTF-8 bytes as \xNN, and anything past `max_bytes` cut with
// a note of how much was cut. Every reader echoes user text through this.
std::string printable(std::string_view text, size_t max_bytes = 80);

// Paths are bytes, JSON strings are UTF-8. A path (or a name made from one) recorded in JSON goes
// through path_to_json: a backslash is written "\\" and a byte that is not part of valid UTF-8
// "\xNN" (two lowercase hex digits); everything else stays. path_from_json reverses it exactly,
// so a state file or a result names the very file it came from (docs/limits.md, "Paths").
std::string path_to_json(std::string_view bytes);
std::string path_from_json(std::string_view text, const std::string& where);

// Every reader and every flag check throws this with one line that names the file, line or
// field and says what was expected. The CLI prints it and exits non-zero; the viewer shows it.
// The message is passed through printable() (at kMaxErrorBytes), so whatever a reader echoes
// from a hostile file, an error never spans two lines or megabytes.
class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& message)
      : std::runtime_error(printable(message, kMaxErrorBytes)) {}
};

[[noreturn]] inline void fail(const std::string& message) { throw Error(message); }

// Grows v to at least n elements; never shrinks, so a workspace reaches its size once.
template <typename T>
inline T* ensure(std::vector<T>& v, size_t n) {
  if (v.size() < n) v.resize(n);
  return v.data();
}

// A workspace owned by the calling thread and shared by every call that names the same slot:
// backward passes take their scratch here, so that one layer after another reuses the lines
// the previous layer left in the cache instead of each touching its own (cold) buffers.
template <typename T, int kSlot>
inline T* thread_scratch(size_t n) {
  thread_local std::vector<T> buffer;
  return ensure(buffer, n);
}

// For the programs' main(): keep freed heap memory in the process instead of returning it to
// the system at each free. Eigen's GEMM allocates its packing buffers per product, and the
// scorer's M-row products then page-faulted their way through fresh pages on every call (half
// of a scorer call at M = 100). A no-op where the C library has no mallopt.
void keep_freed_memory();

// Asks for the cache line at p in a writable state ahead of a store (PREFETCHW on x86). A line
// the other core has read since it was last written here otherwise costs a slow invalidation
// at the store itself: measured on this project's 2-core VM, a pass that rewrites 6.8 MB the
// other thread has read ran 2.1× slower without it (bench/bench_shared_lines.cpp;
// docs/performance.md, "Barriers and shared lines"). Changes no result and never faults;
// callers keep p inside the buffer all the same.
inline void prefetch_for_write(const void* p) {
#if defined(__GNUC__)
  __builtin_prefetch(p, 1, 3);
#else
  (void)p;
#endif
}

// A message for the user that is not an error (a file loaded without verification, ...). Each
// distinct text goes to the handler once per process; the default handler prints
// "note: TEXT" to stderr. The viewer routes notices into its window.
using NoticeHandler = void (*)(const std::string& text);
void set_notice_handler(NoticeHandler handler);
void notice(const std::string& text);

// Where an output goes. Outputs replace regular files only: a symbolic link is followed to the
// file it names (created when missing; the link stays), an existing character device
// (/dev/null, /dev/stdout) or FIFO is written through, anything else (a directory, a socket, a
// block device) is refused with one line naming the path. /dev/stdout, /dev/fd/N and
// /proc/PID/fd/N name an open descriptor and are written through (`descriptor`).
struct OutputTarget {
  enum class Kind { new_file, regular, character_device, fifo, descriptor };
  std::string path;  // the link's target where `path` was a link
  Kind kind = Kind::new_file;
  unsigned mode = 0;  // a regular file's permission bits, which the new file keeps; for a
                      // descriptor, the st_mode of what it leads to
  // Replaced by renaming a temporary over it (a file, existing or not), not written through.
  bool renamed_into_place() const { return kind == Kind::new_file || kind == Kind::regular; }
};
OutputTarget resolve_output(const std::string& path);

// Writes `bytes` to `path` through a temporary file in the same folder, fsync and a rename, so
// a crash, a kill or a full disk never leaves a half-written file where the user's old one was.
// The temporary (PATH.tmp.PID.N) is removed on failure and on SIGINT/SIGTERM/SIGHUP; one left by
// a process that was killed outright (SIGKILL, power loss) is removed by the next write to PATH.
// A device or FIFO output (resolve_output) is written through instead; a FIFO with no reader is
// a one-line error, not a wait.
void write_file_atomic(const std::string& path, const std::string& bytes);

// Writes `bytes` straight through a character device or FIFO (resolve_output's kinds).
void write_through(const OutputTarget& target, const std::string& bytes);

// For writers that need a path of their own (OpenCV's video writer picks the container by the
// extension): a temporary named PATH.tmp.PID.N`extension` beside the output's target (in
// $TMPDIR when the output is a device or FIFO), removed by the destructor and on
// SIGINT/SIGTERM/SIGHUP unless publish() moved it over the output (or wrote it through).
class TemporaryOutput {
 public:
  explicit TemporaryOutput(const std::string& path, const std::string& extension = "");
  // For a caller that has resolved the output already.
  explicit TemporaryOutput(OutputTarget target, const std::string& extension = "");
  ~TemporaryOutput();
  TemporaryOutput(const TemporaryOutput&) = delete;
  TemporaryOutput& operator=(const TemporaryOutput&) = delete;

  const std::string& path() const { return path_; }
  const OutputTarget& target() const { return target_; }
  void publish();

 private:
  OutputTarget target_;
  std::filesystem::path folder_;  // where the temporary is
  std::string path_;
  int slot_ = -1;
  bool published_ = false;
};

// An exclusive lock on PATH (flock), held while the object lives, with the holder's PID written
// into the file. A second holder is refused at once with one line naming `what` and that PID;
// the kernel drops the lock when its process dies, however it dies, so a lock left behind never
// blocks. The file itself stays (removing it would race with a process that just opened it).
class FileLock {
 public:
  FileLock(const std::string& path, const std::string& what);
  ~FileLock();
  FileLock(const FileLock&) = delete;
  FileLock& operator=(const FileLock&) = delete;

 private:
  int fd_ = -1;
};

// Reads a whole regular file. Refuses directories, devices, FIFOs and sockets (a read of
// /dev/urandom never ends, a FIFO blocks) and files larger than `max_bytes`, each with a
// one-line message naming the path. Readers pass their own limit (docs/limits.md).
constexpr uint64_t kDefaultMaxFileBytes = uint64_t(1) << 30;
std::string read_file(const std::string& path, uint64_t max_bytes = kDefaultMaxFileBytes);

// SHA-256 of a byte string, as 64 lowercase hex digits (FIPS 180-4). Weights and checkpoints
// written by dice carry one over their contents, verified on load.
std::string sha256_hex(std::string_view bytes);
class Sha256 {
 public:
  Sha256();
  void update(const void* data, size_t bytes);
  std::string hex_digest();  // finishes the hash; call once

 private:
  void block(const unsigned char* p);
  uint32_t state_[8];
  unsigned char buffer_[64];
  uint64_t total_bytes_ = 0;
  size_t buffered_ = 0;
};

}  // namespace dice
