// A read-only view of a whole regular file, mapped rather than read: a prediction set of
// gigabytes opens in the time its checks take, and only the pages a reader touches are loaded.
// The same class holds bytes already in memory (tests, the fuzz targets).
#pragma once

#include <cstdint>
#include <memory>
#include <string>

namespace dice {

class MappedFile {
 public:
  // Refuses what read_file refuses (a directory, a device, a FIFO, a file over max_bytes), each
  // with one line naming the path. A file truncated by another process while it is mapped
  // would fault on the lost pages: dice maps only files it reads, and never writes over one.
  static std::shared_ptr<const MappedFile> open(const std::string& path, uint64_t max_bytes);
  static std::shared_ptr<const MappedFile> from_bytes(std::string bytes, const std::string& name);
  ~MappedFile();
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;

  const unsigned char* data() const { return data_; }
  uint64_t size() const { return size_; }
  const std::string& path() const { return path_; }

 private:
  MappedFile() = default;
  const unsigned char* data_ = nullptr;
  uint64_t size_ = 0;
  void* mapping_ = nullptr;  // munmap'ed by the destructor
  std::string owned_;        // from_bytes
  std::string path_;
};

}  // namespace dice
