// Shared helpers of the fuzz targets. Contract checked by every target: malformed input throws the parser's own
// exception type (afg::Error, afg::ref::ModelError, afg::eval::Error); any other exception, a crash, a sanitizer
// report, a leak or a hang is a finding.
#pragma once

#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <string>

namespace afg::fuzz {

// Writes the input to a per-process scratch file (the readers under test take paths) and returns its path.
inline const std::string& scratch_file(const std::uint8_t* data, std::size_t size, const char* suffix) {
  static const std::string path = [&] {
    const char* dir = ::access("/dev/shm", W_OK) == 0 ? "/dev/shm" : "/tmp";
    return std::string(dir) + "/afg_fuzz_" + std::to_string(::getpid()) + suffix;
  }();
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (f == nullptr) __builtin_trap();
  if (size > 0 && std::fwrite(data, 1, size, f) != size) __builtin_trap();
  std::fclose(f);
  return path;
}

}  // namespace afg::fuzz
