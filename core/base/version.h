// The release this build is: CMake's project(VERSION), which python/pyproject.toml repeats
// (tests/version_test.sh checks the two agree). Numbering: docs/history.md.
#pragma once

namespace dice {

const char* version();

}  // namespace dice
