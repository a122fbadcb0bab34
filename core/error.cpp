#include "core/error.h"

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <cstdlib>

namespace matgat {

void throw_config_error(std::string_view key, std::string_view value, std::string_view expected) {
  throw Error(cat("config key '", key, "': got ", value, ", expected ", expected));
}

int edit_distance(std::string_view a, std::string_view b) {
  std::vector<int> row(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) row[j] = static_cast<int>(j);
  for (size_t i = 1; i <= a.size(); ++i) {
    int diag = row[0];
    row[0] = static_cast<int>(i);
    for (size_t j = 1; j <= b.size(); ++j) {
      const int up = row[j];
      const bool same = std::tolower(static_cast<unsigned char>(a[i - 1])) ==
                        std::tolower(static_cast<unsigned char>(b[j - 1]));
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diag + (same ? 0 : 1)});
      diag = up;
    }
  }
  return row[b.size()];
}

std::string closest_name(std::string_view name, const std::vector<std::string>& valid) {
  std::string best;
  int best_d = 1 << 30;
  for (const auto& v : valid) {
    const int d = edit_distance(name, v);
    if (d < best_d) best_d = d, best = v;
  }
  return best;
}

void throw_unknown_name(std::string_view what, std::string_view name, const std::vector<std::string>& valid) {
  std::string list;
  for (const auto& v : valid) list += (list.empty() ? "" : ", ") + v;
  throw Error(cat("unknown ", what, " '", name, "'; did you mean '", closest_name(name, valid), "'? (valid: ", list, ")"));
}

void check_failed(const char* file, int line, const char* cond, const std::string& msg) {
  std::fprintf(stderr, "%s:%d: check failed: %s%s%s\n", file, line, cond, msg.empty() ? "" : ": ", msg.c_str());
  std::fflush(stderr);
  std::abort();
}

}  // namespace matgat
