// Errors at the boundaries (config, files, dependencies) and checks for broken invariants.
//
// Boundaries throw matgat::Error with one line that names the key, the value and what was
// expected; the `matgat` command prints it and exits non-zero. Invariants inside the product
// use MATGAT_CHECK, which prints file:line and aborts: those are bugs, not user errors.
#pragma once

#include <sstream>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace matgat {

// One-line error for bad input: config keys, files, dependencies.
class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& message) : std::runtime_error(message) {}
};

// Builds a message from streamable parts: cat("key ", k, " = ", v).
template <typename... Parts>
std::string cat(const Parts&... parts) {
  std::ostringstream os;
  (os << ... << parts);
  return os.str();
}

// "config key 'envs': got -3, expected an integer in [1, 65536]"
[[noreturn]] void throw_config_error(std::string_view key, std::string_view value, std::string_view expected);

// "unknown map 'mm3'; did you mean 'MMM'? (valid: 3m, 8m, ...)"
[[noreturn]] void throw_unknown_name(std::string_view what, std::string_view name,
                                     const std::vector<std::string>& valid);

// The valid name closest to `name` by edit distance (case-insensitive); empty if `valid` is empty.
std::string closest_name(std::string_view name, const std::vector<std::string>& valid);

// Levenshtein distance, case-insensitive.
int edit_distance(std::string_view a, std::string_view b);

[[noreturn]] void check_failed(const char* file, int line, const char* cond, const std::string& msg);

}  // namespace matgat

// MATGAT_CHECK(cond, parts...): abort with file:line when an invariant is broken.
#define MATGAT_CHECK(cond, ...)                                                       \
  do {                                                                                \
    if (__builtin_expect(!(cond), 0))                                                 \
      ::matgat::check_failed(__FILE__, __LINE__, #cond, ::matgat::cat("" __VA_OPT__(, ) __VA_ARGS__)); \
  } while (0)

#ifdef NDEBUG
#define MATGAT_DCHECK(cond, ...) \
  do {                           \
  } while (0)
#else
#define MATGAT_DCHECK(cond, ...) MATGAT_CHECK(cond __VA_OPT__(, ) __VA_ARGS__)
#endif
