#include "core/buffer.h"

#include <cstdint>
#include <new>

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace matgat {

namespace {

bool is_huge(size_t bytes) { return bytes >= kHugeBlockMin; }

// The allocation's alignment and rounded size for a block of `bytes`.
size_t block_alignment(size_t bytes) { return is_huge(bytes) ? kHugePage : kAlign; }
size_t block_size(size_t bytes) { return round_up(bytes, block_alignment(bytes)); }

#if defined(__linux__)
// A huge block straight from the kernel: an anonymous mapping 2 MiB longer than the block, trimmed
// to the 2 MiB aligned part. Its pages are zero when first touched, so nothing is written here and
// pages the program never touches (the rows of an arena sized for a batch it runs in chunks) cost
// neither memory nor set-up time.
void* map_huge(size_t size) {
  void* m = ::mmap(nullptr, size + kHugePage, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  if (m == MAP_FAILED) throw std::bad_alloc();
  const uintptr_t base = reinterpret_cast<uintptr_t>(m), start = round_up(base, kHugePage);
  if (start > base) ::munmap(m, start - base);
  if (const size_t tail = base + size + kHugePage - (start + size)) ::munmap(reinterpret_cast<void*>(start + size), tail);
  void* p = reinterpret_cast<void*>(start);
#if defined(MADV_HUGEPAGE)
  // Advice only: without THP the block stays on small pages, so the result is not checked.
  (void)::madvise(p, size, MADV_HUGEPAGE);
#endif
  return p;
}
#endif

}  // namespace

void* allocate_block(size_t bytes) {
  const size_t size = block_size(bytes);
#if defined(__linux__)
  if (is_huge(bytes)) return map_huge(size);
#endif
  void* p = ::operator new(size, std::align_val_t(block_alignment(bytes)));
  std::memset(p, 0, bytes);
  return p;
}

void free_block(void* p, size_t bytes) noexcept {
#if defined(__linux__)
  if (is_huge(bytes)) {
    ::munmap(p, block_size(bytes));
    return;
  }
#endif
  ::operator delete(p, std::align_val_t(block_alignment(bytes)));
}

}  // namespace matgat
