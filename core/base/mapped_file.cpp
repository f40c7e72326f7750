#include "core/base/mapped_file.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "core/base/common.h"

namespace dice {

std::shared_ptr<const MappedFile> MappedFile::open(const std::string& path, uint64_t max_bytes) {
  if (path.empty()) fail("cannot read a file with an empty path");
  struct stat info {};
  if (::stat(path.c_str(), &info) != 0) fail(path + ": cannot open (" + std::strerror(errno) + ")");
  if (S_ISDIR(info.st_mode)) fail(path + ": is a directory, expected a file");
  if (!S_ISREG(info.st_mode)) fail(path + ": is not a regular file; dice reads regular files only");
  // O_NONBLOCK: should the path be swapped for a FIFO after the stat, open still returns.
  const int fd = ::open(path.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC | O_NOCTTY);
  if (fd < 0) fail(path + ": cannot open (" + std::strerror(errno) + ")");
  struct stat opened {};
  if (::fstat(fd, &opened) != 0 || !S_ISREG(opened.st_mode)) {
    ::close(fd);
    fail(path + ": is not a regular file; dice reads regular files only");
  }
  const uint64_t size = static_cast<uint64_t>(opened.st_size);
  if (size > max_bytes) {
    ::close(fd);
    fail(path + ": is " + std::to_string(size) + " bytes, more than this reader's limit of " +
         std::to_string(max_bytes) + " bytes (docs/limits.md)");
  }
  std::shared_ptr<MappedFile> file(new MappedFile());
  file->path_ = path;
  file->size_ = size;
  if (size > 0) {
    void* map = ::mmap(nullptr, size, PROT_READ, MAP_PRIVATE, fd, 0);
    if (map == MAP_FAILED) {
      const std::string why = std::strerror(errno);
      ::close(fd);
      fail(path + ": cannot map (" + why + ")");
    }
    ::madvise(map, size, MADV_SEQUENTIAL);
    file->mapping_ = map;
    file->data_ = static_cast<const unsigned char*>(map);
  } else {
    file->data_ = reinterpret_cast<const unsigned char*>(file->owned_.data());
  }
  ::close(fd);
  return file;
}

std::shared_ptr<const MappedFile> MappedFile::from_bytes(std::string bytes,
                                                         const std::string& name) {
  std::shared_ptr<MappedFile> file(new MappedFile());
  file->owned_ = std::move(bytes);
  file->data_ = reinterpret_cast<const unsigned char*>(file->owned_.data());
  file->size_ = file->owned_.size();
  file->path_ = name;
  return file;
}

MappedFile::~MappedFile() {
  if (mapping_) ::munmap(mapping_, size_);
}

}  // namespace dice
