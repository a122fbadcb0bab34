// Single-owner aligned buffers and a scratch arena, so hot paths never allocate.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <new>
#include <span>
#include <type_traits>
#include <utility>
#include <vector>

#include "core/error.h"

namespace matgat {

inline constexpr size_t kAlign = 64;  // one cache line; also the AVX-512 vector width

inline size_t round_up(size_t n, size_t a) { return (n + a - 1) / a * a; }

// Blocks of at least kHugeBlockMin bytes are 2 MiB aligned, whole 2 MiB pages, and advised for
// transparent huge pages (Linux, THP in "madvise" mode as on Debian 12): a 27m_vs_30m PPO update
// streams ~2 GB of activations, and on 4 KiB pages every page is a TLB walk in the update and a
// page fault at set-up (~10 us each on a VM). They are mapped from the kernel, whose pages are zero
// and faulted in on first touch, so a block's untouched pages take no memory. Smaller blocks take
// the heap's pages (zero-filled).
inline constexpr size_t kHugePage = size_t{2} << 20;
inline constexpr size_t kHugeBlockMin = size_t{4} << 20;

// Zero-filled block of `bytes` bytes (> 0), kAlign aligned; free with free_block(p, bytes).
void* allocate_block(size_t bytes);
void free_block(void* p, size_t bytes) noexcept;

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
    data_ = static_cast<T*>(allocate_block(n * sizeof(T)));
    size_ = n;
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
    if (data_) free_block(data_, size_ * sizeof(T));
    data_ = nullptr;
    size_ = 0;
  }
  T* data_ = nullptr;
  size_t size_ = 0;
};

// The standard allocator interface over allocate_block, for std::vectors that should get the same
// pages (vecenv/step_buffers.h: E envs' obs, 142 MB at 27m_vs_30m x 1024 envs).
template <typename T>
struct BlockAllocator {
  using value_type = T;
  BlockAllocator() = default;
  template <typename U>
  BlockAllocator(const BlockAllocator<U>&) noexcept {}
  T* allocate(size_t n) { return static_cast<T*>(allocate_block(n * sizeof(T))); }
  void deallocate(T* p, size_t n) noexcept { free_block(p, n * sizeof(T)); }
  friend bool operator==(const BlockAllocator&, const BlockAllocator&) { return true; }
};
template <typename T>
using BlockVector = std::vector<T, BlockAllocator<T>>;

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
