// Shared types of the core library: row-major float matrices, 2-D points, the user-facing error.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

namespace dice {

// Batches are row-major: one row per token (sample × time step), one column per feature.
using Mat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MatD = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MatMap = Eigen::Map<Mat>;
using CMatMap = Eigen::Map<const Mat>;
using Vec2 = Eigen::Vector2d;

// Every reader and every flag check throws this with one line that names the file, line or
// field and says what was expected. The CLI prints it and exits non-zero; the viewer shows it.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

[[noreturn]] inline void fail(const std::string& message) { throw Error(message); }

// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so a
// crash or a full disk never leaves a half-written file where the user's old one was.
void write_file_atomic(const std::string& path, const std::string& bytes);
std::string read_file(const std::string& path);

}  // namespace dice
