// `--config FILE`: a flat JSON object whose keys are a subcommand's long flag names
// (kebab-case, without the dashes). It is turned into command-line tokens placed before the
// user's own arguments, so flags given on the command line win over the file.
#pragma once

#include <string>
#include <string_view>
#include <vector>

namespace matgat {

struct FlagInfo {
  std::string name;  // "envs", "no-checkpoint"
  bool is_flag = false;  // boolean flag (takes no value; false is spelt --no-<name>)
};

// Parses `text` (from file `source`) and returns argv tokens. Throws matgat::Error with one line
// naming the file and key for: malformed JSON, a non-object top level, an unknown key (with the
// closest valid name), a value of the wrong type (objects, null, non-bool for a flag), or input
// larger than 1 MiB / deeper than 4 levels.
std::vector<std::string> config_to_args(std::string_view text, const std::string& source,
                                        const std::vector<FlagInfo>& flags);

}  // namespace matgat
