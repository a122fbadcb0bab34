// Counts heap allocations made by this thread, so a test can assert that a hot path
// (step, act, evaluate, backward, update) allocates nothing after warm-up.
#pragma once

#include <cstdint>

namespace matgat::test {

// Allocations on the calling thread since program start: operator new, and also malloc and its
// relatives except under AddressSanitizer (see alloc_counter.cpp).
int64_t thread_allocations();

// RAII: allocations on this thread between construction and count().
class AllocationScope {
 public:
  AllocationScope() : start_(thread_allocations()) {}
  int64_t count() const { return thread_allocations() - start_; }

 private:
  int64_t start_;
};

}  // namespace matgat::test
