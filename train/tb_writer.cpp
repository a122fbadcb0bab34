#include "train/tb_writer.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>

#include "core/atomic_file.h"
#include "core/error.h"

namespace matgat {

uint32_t masked_crc32c(const void* data, size_t n) {
  const uint32_t c = crc32c(data, n);
  return ((c >> 15) | (c << 17)) + 0xa282ead8u;
}

namespace {

void put_varint(std::vector<uint8_t>& b, uint64_t v) {
  while (v >= 0x80) b.push_back(static_cast<uint8_t>(v | 0x80)), v >>= 7;
  b.push_back(static_cast<uint8_t>(v));
}
void put_fixed(std::vector<uint8_t>& b, const void* p, size_t n) {
  const size_t o = b.size();
  b.resize(o + n);
  if (n) std::memcpy(b.data() + o, p, n);
}
void put_bytes_field(std::vector<uint8_t>& b, uint32_t field, const void* p, size_t n) {
  put_varint(b, (field << 3) | 2);
  put_varint(b, n);
  put_fixed(b, p, n);
}
void put_le(std::vector<uint8_t>& b, uint64_t v, int bytes) {
  for (int i = 0; i < bytes; ++i) b.push_back(static_cast<uint8_t>(v >> (8 * i)));
}

}  // namespace

TbWriter::~TbWriter() { close(); }

void TbWriter::open(const std::string& dir) {
  close();
  char host[256] = "localhost";
  ::gethostname(host, sizeof(host) - 1);
  const double now = std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
  path_ = cat(dir, "/events.out.tfevents.", static_cast<int64_t>(now), ".", host, ".", ::getpid());
  f_ = std::fopen(path_.c_str(), "wb");
  if (!f_) throw Error(cat("cannot create TensorBoard file '", path_, "': ", std::strerror(errno)));
  event_.clear();
  event_.push_back(0x09);  // wall_time, fixed64
  put_fixed(event_, &now, 8);
  const std::string_view ver = "brain.Event:2";
  put_bytes_field(event_, 3, ver.data(), ver.size());
  write_record(event_);
  flush();
}

void TbWriter::add_scalar(std::string_view tag, int64_t step, float value, double wall_time) {
  if (!f_) return;
  value_.clear();
  put_bytes_field(value_, 1, tag.data(), tag.size());
  value_.push_back(0x15);  // simple_value, fixed32
  put_fixed(value_, &value, 4);
  summary_.clear();
  put_bytes_field(summary_, 1, value_.data(), value_.size());
  event_.clear();
  event_.push_back(0x09);
  put_fixed(event_, &wall_time, 8);
  event_.push_back(0x10);  // step, varint
  put_varint(event_, static_cast<uint64_t>(step));
  put_bytes_field(event_, 5, summary_.data(), summary_.size());
  write_record(event_);
}

void TbWriter::write_record(const std::vector<uint8_t>& payload) {
  std::vector<uint8_t> head;
  put_le(head, payload.size(), 8);
  const uint32_t lc = masked_crc32c(head.data(), 8);
  put_le(head, lc, 4);
  const uint32_t pc = masked_crc32c(payload.data(), payload.size());
  uint8_t tail[4];
  for (int i = 0; i < 4; ++i) tail[i] = static_cast<uint8_t>(pc >> (8 * i));
  if (std::fwrite(head.data(), 1, head.size(), f_) != head.size() ||
      std::fwrite(payload.data(), 1, payload.size(), f_) != payload.size() || std::fwrite(tail, 1, 4, f_) != 4)
    throw Error(cat("cannot write TensorBoard file '", path_, "': ", std::strerror(errno)));
}

void TbWriter::flush() {
  if (f_) std::fflush(f_);
}

void TbWriter::close() {
  if (f_) std::fclose(f_);
  f_ = nullptr;
}

namespace {

struct Reader {
  const uint8_t* p;
  const uint8_t* end;
  bool ok = true;
  uint64_t varint() {
    uint64_t v = 0;
    for (int s = 0; s < 64 && p < end; s += 7) {
      const uint8_t b = *p++;
      v |= static_cast<uint64_t>(b & 0x7f) << s;
      if (!(b & 0x80)) return v;
    }
    ok = false;
    return 0;
  }
  bool take(size_t n) { return static_cast<size_t>(end - p) >= n ? true : (ok = false); }
};

// Skips a field of wire type wt; false if malformed.
bool skip_field(Reader& r, uint32_t wt) {
  if (wt == 0) return r.varint(), r.ok;
  const size_t n = wt == 1 ? 8 : wt == 5 ? 4 : wt == 2 ? r.varint() : SIZE_MAX;
  if (n == SIZE_MAX || !r.take(n)) return false;
  r.p += n;
  return true;
}

bool parse_value(Reader r, std::pair<std::string, float>& out) {
  while (r.p < r.end && r.ok) {
    const uint64_t key = r.varint();
    const uint32_t field = static_cast<uint32_t>(key >> 3), wt = static_cast<uint32_t>(key & 7);
    if (field == 1 && wt == 2) {
      const size_t n = r.varint();
      if (!r.take(n)) return false;
      out.first.assign(reinterpret_cast<const char*>(r.p), n);
      r.p += n;
    } else if (field == 2 && wt == 5) {
      if (!r.take(4)) return false;
      std::memcpy(&out.second, r.p, 4);
      r.p += 4;
    } else if (!skip_field(r, wt)) {
      return false;
    }
  }
  return r.ok;
}

bool parse_event(Reader r, TbEvent& ev) {
  while (r.p < r.end && r.ok) {
    const uint64_t key = r.varint();
    const uint32_t field = static_cast<uint32_t>(key >> 3), wt = static_cast<uint32_t>(key & 7);
    if (field == 1 && wt == 1) {
      if (!r.take(8)) return false;
      std::memcpy(&ev.wall_time, r.p, 8);
      r.p += 8;
    } else if (field == 2 && wt == 0) {
      ev.step = static_cast<int64_t>(r.varint());
    } else if ((field == 3 || field == 5) && wt == 2) {
      const size_t n = r.varint();
      if (!r.take(n)) return false;
      if (field == 3) ev.file_version.assign(reinterpret_cast<const char*>(r.p), n);
      Reader s{r.p, r.p + n};
      r.p += n;
      // summary: repeated Value value = 1
      while (field == 5 && s.p < s.end && s.ok) {
        const uint64_t k = s.varint();
        if ((k >> 3) == 1 && (k & 7) == 2) {
          const size_t m = s.varint();
          if (!s.take(m)) return false;
          std::pair<std::string, float> v;
          if (!parse_value(Reader{s.p, s.p + m}, v)) return false;
          ev.scalars.push_back(v);
          s.p += m;
        } else if (!skip_field(s, static_cast<uint32_t>(k & 7))) {
          return false;
        }
      }
      if (!s.ok) return false;
    } else if (!skip_field(r, wt)) {
      return false;
    }
  }
  return r.ok;
}

uint64_t get_le(const uint8_t* p, int bytes) {
  uint64_t v = 0;
  for (int i = 0; i < bytes; ++i) v |= static_cast<uint64_t>(p[i]) << (8 * i);
  return v;
}

}  // namespace

std::vector<TbEvent> read_tb_events(const std::string& path) {
  const std::string data = read_file(path);
  const auto* p = reinterpret_cast<const uint8_t*>(data.data());
  const auto* end = p + data.size();
  std::vector<TbEvent> out;
  for (size_t rec = 0; p < end; ++rec) {
    if (end - p < 12) throw Error(cat("TensorBoard file '", path, "': record ", rec, " truncated in its header"));
    const uint64_t len = get_le(p, 8);
    if (static_cast<uint32_t>(get_le(p + 8, 4)) != masked_crc32c(p, 8))
      throw Error(cat("TensorBoard file '", path, "': record ", rec, " has a bad length CRC"));
    if (static_cast<uint64_t>(end - p) < 16 + len)
      throw Error(cat("TensorBoard file '", path, "': record ", rec, " truncated in its payload"));
    const uint8_t* payload = p + 12;
    if (static_cast<uint32_t>(get_le(payload + len, 4)) != masked_crc32c(payload, len))
      throw Error(cat("TensorBoard file '", path, "': record ", rec, " has a bad payload CRC"));
    TbEvent ev;
    if (!parse_event(Reader{payload, payload + len}, ev))
      throw Error(cat("TensorBoard file '", path, "': record ", rec, " is not a valid Event protobuf"));
    out.push_back(std::move(ev));
    p = payload + len + 4;
  }
  return out;
}

}  // namespace matgat
