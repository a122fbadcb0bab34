// Files that are either the old version or the complete new one, never half-written.
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <string_view>

namespace matgat {

// Writes `bytes` to path.tmp.<pid>, fsyncs it, renames it over `path` and fsyncs the folder.
// Throws matgat::Error naming the file and the failing call; on failure `path` is untouched and
// the temp file is removed.
void write_file_atomic(const std::string& path, std::span<const uint8_t> bytes);
void write_file_atomic(const std::string& path, std::string_view text);

// Reads a whole file; throws matgat::Error naming the file if it cannot.
std::string read_file(const std::string& path);

// CRC-32C (Castagnoli), as TFRecord and our checkpoints use.
uint32_t crc32c(const void* data, size_t n, uint32_t crc = 0);

}  // namespace matgat
