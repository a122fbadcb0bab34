// A small TensorBoard event-file writer of our own: TFRecord framing (length, masked CRC-32C of
// the length, payload, masked CRC-32C of the payload) around hand-encoded Event protobufs
// (tensorflow/core/util/event.proto: wall_time = 1 double, step = 2 int64, file_version = 3
// string, summary = 5; summary.proto: Summary.value = 1, Value.tag = 1, Value.simple_value = 2).
#pragma once

#include <cstdint>
#include <cstdio>
#include <string>
#include <string_view>
#include <vector>

namespace matgat {

// TFRecord's CRC mask: ((crc >> 15) | (crc << 17)) + 0xa282ead8.
uint32_t masked_crc32c(const void* data, size_t n);

class TbWriter {
 public:
  TbWriter() = default;
  ~TbWriter();
  TbWriter(const TbWriter&) = delete;
  TbWriter& operator=(const TbWriter&) = delete;

  // Creates dir/events.out.tfevents.<time>.<host>.<pid> and writes the file_version event.
  void open(const std::string& dir);
  bool is_open() const { return f_ != nullptr; }
  const std::string& path() const { return path_; }
  // One scalar event (tag, step, value) at wall_time (seconds since the epoch).
  void add_scalar(std::string_view tag, int64_t step, float value, double wall_time);
  void flush();
  void close();

 private:
  void write_record(const std::vector<uint8_t>& payload);
  std::FILE* f_ = nullptr;
  std::string path_;
  std::vector<uint8_t> event_, summary_, value_;  // scratch, reused
};

// What a reader sees in one event (for tests and `matgat` tools).
struct TbEvent {
  double wall_time = 0;
  int64_t step = 0;
  std::string file_version;
  std::vector<std::pair<std::string, float>> scalars;
};

// Reads every record of an event file, checking both CRCs of each; throws matgat::Error naming the
// file, the record and the reason on a bad frame.
std::vector<TbEvent> read_tb_events(const std::string& path);

}  // namespace matgat
