// Single-owner aligned buffers and a scratch arena, so hot paths never allocate.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <new>
#include <span>
#include <type_traits>
#include <utility>

#include "core/error.h"

namespace matgat {

inline constexpr size_t kAlign = 64;  // one cache line; also the AVX-512 vector width

inline size_t round_up(size_t n, size_t a) { return (n + a - 1) / a * a; }

// Owning, 64-byte aligned, zero-initialised array of trivially copyable T. Move-only.
template <typename T>
class Buffer {
  static_assert(std::is_trivially_copyable_v<T>, "Buffer holds plain data only");

 public:
  Buffer() = default;
  explicit Buffer(size_t n) { resize(n); }
  Buffer(const Buffer&) = delete;
  Buffer& operator=(const Buffer&) = delete;
  Buffer(Buffer&& o) noexcept : data_(std::exchange(o.data_, nullptr)), size_(std::exchange(o.size_, 0)) {}
  Buffer& operator=(Buffer&& o) noexcept {
    if (this != &o) {
      release();
      data_ = std::exchange(o.data_, nullptr);
      size_ = std::exchange(o.size_, 0);
    }
    return *this;
  }
  ~Buffer() { release(); }

  // Reallocates to n zeroed elements (contents are not kept).
  void resize(size_t n) {
    release();
    if (n == 0) return;
    data_ = static_cast<T*>(::operator new(round_up(n * sizeof(T), kAlign), std::align_val_t(kAlign)));
    size_ = n;
    std::memset(static_cast<void*>(data_), 0, n * sizeof(T));
  }
  void zero() {
    if (size_) std::memset(static_cast<void*>(data_), 0, size_ * sizeof(T));
  }

  T* data() { return data_; }
  const T* data() const { return data_; }
  size_t size() const { return size_; }
  T& operator[](size_t i) { return data_[i]; }
  const T& operator[](size_t i) const { return data_[i]; }
  T* begin() { return data_; }
  T* end() { return data_ + size_; }
  const T* begin() const { return data_; }
  const T* end() const { return data_ + size_; }
  std::span<T> span() { return {data_, size_}; }
  std::span<const T> span() const { return {data_, size_}; }

 private:
  void release() {
    if (data_) ::operator delete(static_cast<void*>(data_), std::align_val_t(kAlign));
    data_ = nullptr;
    size_ = 0;
  }
  T* data_ = nullptr;
  size_t size_ = 0;
};

// Bump allocator over one aligned block. mark()/reset(mark) free everything allocated after the
// mark. Sized once (reserve) from computed sizes; a request past capacity is a bug (CHECK), so a
// hot path that runs on an arena provably does not touch the heap.
class Arena {
 public:
  Arena() = default;
  explicit Arena(size_t bytes) { reserve(bytes); }

  // (Re)allocates the block; only legal when nothing is allocated.
  void reserve(size_t bytes) {
    MATGAT_CHECK(used_ == 0, "Arena::reserve with live allocations");
    block_.resize(round_up(bytes, kAlign));
    ++grow_count_;
  }

  template <typename T>
  T* alloc(size_t n) {
    static_assert(std::is_trivially_copyable_v<T>);
    const size_t bytes = round_up(n * sizeof(T), kAlign);
    MATGAT_CHECK(used_ + bytes <= block_.size(), "arena exhausted: need ", used_ + bytes, " bytes, have ", block_.size());
    T* p = reinterpret_cast<T*>(block_.data() + used_);
    used_ += bytes;
    high_water_ = used_ > high_water_ ? used_ : high_water_;
    return p;
  }
  // alloc() and zero-fill.
  template <typename T>
  T* alloc_zeroed(size_t n) {
    T* p = alloc<T>(n);
    std::memset(static_cast<void*>(p), 0, n * sizeof(T));
    return p;
  }

  size_t mark() const { return used_; }
  void reset(size_t mark = 0) {
    MATGAT_CHECK(mark <= used_, "Arena::reset past the current top");
    used_ = mark;
  }

  size_t capacity() const { return block_.size(); }
  size_t used() const { return used_; }
  size_t high_water() const { return high_water_; }
  int grow_count() const { return grow_count_; }  // how many times the block was (re)allocated

  // Bytes alloc<T>(n) takes, for sizing an arena from shapes before use.
  template <typename T>
  static size_t bytes_for(size_t n) { return round_up(n * sizeof(T), kAlign); }

 private:
  Buffer<unsigned char> block_;
  size_t used_ = 0;
  size_t high_water_ = 0;
  int grow_count_ = 0;
};

}  // namespace matgat
