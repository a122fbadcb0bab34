#include "core/buffer.h"

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace matgat {

namespace {

bool is_huge(size_t bytes) { return bytes >= kHugeBlockMin; }

// The allocation's alignment and rounded size for a block of `bytes`.
size_t block_alignment(size_t bytes) { return is_huge(bytes) ? kHugePage : kAlign; }
size_t block_size(size_t bytes) { return round_up(bytes, block_alignment(bytes)); }

}  // namespace

void* allocate_block(size_t bytes) {
  const size_t size = block_size(bytes);
  void* p = ::operator new(size, std::align_val_t(block_alignment(bytes)));
#if defined(MADV_HUGEPAGE)
  // Advice only: without THP the block stays on small pages, so the result is not checked.
  if (is_huge(bytes)) (void)::madvise(p, size, MADV_HUGEPAGE);
#endif
  std::memset(p, 0, bytes);
  return p;
}

void free_block(void* p, size_t bytes) noexcept {
  ::operator delete(p, std::align_val_t(block_alignment(bytes)));
}

}  // namespace matgat
