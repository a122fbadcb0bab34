// libFuzzer target for the --config reader: any input either parses into flags or throws
// matgat::Error; nothing else (no crash, no other exception, no sanitizer report).
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "apps/config_file.h"
#include "core/error.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::vector<matgat::FlagInfo> flags = {
      {"envs", false}, {"env", false}, {"seed", false}, {"steps", false}, {"json", true}, {"threads", false}};
  try {
    const auto args = matgat::config_to_args(std::string_view(reinterpret_cast<const char*>(data), size), "fuzz.json", flags);
    // Accepted input must come out as "--flag [value]" runs naming only known flags.
    for (size_t i = 0; i < args.size(); ++i) {
      const std::string& a = args[i];
      if (a.rfind("--", 0) != 0) __builtin_trap();
      const std::string name = a.substr(2);
      const matgat::FlagInfo* f = nullptr;
      for (const auto& k : flags)
        if (k.name == name || (k.is_flag && "no-" + k.name == name)) f = &k;
      if (!f) __builtin_trap();
      if (!f->is_flag) ++i;  // skip its value
      if (i >= args.size() && !f->is_flag) __builtin_trap();
    }
  } catch (const matgat::Error&) {
  }
  return 0;
}
