// Runs the `dice` binary built beside the tests and captures its output and exit status.
#pragma once

#include <algorithm>
#include <array>
#include <catch2/catch.hpp>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <sys/wait.h>

struct CliResult {
  int status = -1;
  std::string output;  // stdout and stderr together
};

// `environment`: assignments for the command only, e.g. "DICE_DISABLE_BF16=1".
inline CliResult run_dice(const std::string& arguments, const std::string& environment = "") {
  const std::string command = (environment.empty() ? "" : "env " + environment + " ") +
                              std::string(DICE_CLI_PATH) + " " + arguments + " 2>&1";
  CliResult r;
  FILE* pipe = popen(command.c_str(), "r");
  if (!pipe) return r;
  std::array<char, 4096> buf;
  size_t n;
  while ((n = fread(buf.data(), 1, buf.size(), pipe)) > 0) r.output.append(buf.data(), n);
  const int raw = pclose(pipe);
  r.status = WIFEXITED(raw) ? WEXITSTATUS(raw) : 128 + WTERMSIG(raw);
  return r;
}

// A fresh directory GROUP/NAME under the working directory, one per case: ctest runs test
// cases as parallel processes, so no two cases may share one.
inline std::string fresh_dir(const std::string& group, const std::string& name) {
  const std::filesystem::path dir = std::filesystem::path(group) / name;
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir.string();
}

inline std::string source_path(const std::string& relative) {
  return std::string(DICE_SOURCE_DIR) + "/" + relative;
}

inline std::string data_dir_or_empty() {
  if (const char* env = std::getenv("DICE_DATA")) return env;
  FILE* f = std::fopen((std::string(DICE_TEST_DATA_DIR) + "/README.md").c_str(), "r");
  if (!f) return "";
  std::fclose(f);
  return DICE_TEST_DATA_DIR;
}

// Exactly one line of error text containing every fragment, exit status 1, returned. A file
// without a content hash adds a "note: ... no content hash" line before it; that line is not
// the error.
inline std::string require_one_line_error(const CliResult& r,
                                          std::initializer_list<std::string> fragments) {
  INFO(r.output.substr(0, 2000));
  std::string error = r.output;
  while (error.rfind("note: ", 0) == 0 && error.find("no content hash") < error.find('\n'))
    error = error.substr(error.find('\n') + 1);
  REQUIRE(r.status == 1);
  REQUIRE(std::count(error.begin(), error.end(), '\n') == 1);
  REQUIRE(error.back() == '\n');
  for (const std::string& f : fragments) REQUIRE(error.find(f) != std::string::npos);
  return error;
}
