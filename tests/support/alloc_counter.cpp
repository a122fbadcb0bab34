// Counts heap allocations made by this thread, so a test can assert a hot path allocates nothing.
// Without AddressSanitizer the C allocator itself is interposed (malloc, calloc, realloc and the
// aligned forms, forwarding to glibc's __libc_* entry points), so allocations made by C code or by
// libraries that call malloc directly (Eigen's GEMM packing blocks, MuJoCo) are counted as well
// as operator new. Under ASan, whose runtime owns malloc, only the operator new family is counted.
#include "tests/support/alloc_counter.h"

#include <cerrno>
#include <cstddef>
#include <cstdlib>
#include <new>

#if defined(__SANITIZE_ADDRESS__)
#define MATGAT_COUNT_MALLOC 0
#else
#define MATGAT_COUNT_MALLOC 1
#endif

namespace {
thread_local int64_t t_allocations = 0;
}  // namespace

#if MATGAT_COUNT_MALLOC
extern "C" {
void* __libc_malloc(size_t);
void* __libc_calloc(size_t, size_t);
void* __libc_realloc(void*, size_t);
void* __libc_memalign(size_t, size_t);
void __libc_free(void*);

void* malloc(size_t n) {
  ++t_allocations;
  return __libc_malloc(n);
}
void* calloc(size_t count, size_t n) {
  ++t_allocations;
  return __libc_calloc(count, n);
}
void* realloc(void* p, size_t n) {
  ++t_allocations;
  return __libc_realloc(p, n);
}
void free(void* p) { __libc_free(p); }
void* memalign(size_t align, size_t n) {
  ++t_allocations;
  return __libc_memalign(align, n);
}
void* aligned_alloc(size_t align, size_t n) {
  ++t_allocations;
  return __libc_memalign(align, n);
}
int posix_memalign(void** out, size_t align, size_t n) {
  // the alignment must be a power of two multiple of sizeof(void*) (POSIX)
  if (align < sizeof(void*) || (align & (align - 1)) != 0) return EINVAL;
  ++t_allocations;
  void* p = __libc_memalign(align, n);
  if (!p) return ENOMEM;
  *out = p;
  return 0;
}
}  // extern "C"
#endif

namespace {
// operator new: counted here only when malloc itself is not (one allocation, one count)
void* counted_alloc(std::size_t n, std::size_t align) {
  if (!MATGAT_COUNT_MALLOC) ++t_allocations;
  if (n == 0) n = 1;
  void* p = nullptr;
  if (align <= alignof(std::max_align_t)) p = std::malloc(n);
  else if (posix_memalign(&p, align, n) != 0) p = nullptr;
  if (!p) throw std::bad_alloc();
  return p;
}
}  // namespace

namespace matgat::test {
int64_t thread_allocations() { return t_allocations; }
}  // namespace matgat::test

void* operator new(std::size_t n) { return counted_alloc(n, alignof(std::max_align_t)); }
void* operator new[](std::size_t n) { return counted_alloc(n, alignof(std::max_align_t)); }
void* operator new(std::size_t n, std::align_val_t a) { return counted_alloc(n, static_cast<std::size_t>(a)); }
void* operator new[](std::size_t n, std::align_val_t a) { return counted_alloc(n, static_cast<std::size_t>(a)); }
void* operator new(std::size_t n, const std::nothrow_t&) noexcept {
  try { return counted_alloc(n, alignof(std::max_align_t)); } catch (...) { return nullptr; }
}
void* operator new[](std::size_t n, const std::nothrow_t&) noexcept {
  try { return counted_alloc(n, alignof(std::max_align_t)); } catch (...) { return nullptr; }
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
