#include "apps/config_file.h"

#include <nlohmann/json.hpp>

#include "core/error.h"

namespace matgat {
namespace {

constexpr size_t kMaxConfigBytes = 1 << 20;
constexpr int kMaxDepth = 4;

// Scalars become one token; numbers keep their JSON spelling.
std::string scalar_token(const nlohmann::json& v, const std::string& source, const std::string& key) {
  if (v.is_string()) return v.get<std::string>();
  if (v.is_number_integer() || v.is_number_unsigned() || v.is_number_float()) return v.dump();
  if (v.is_boolean()) return v.get<bool>() ? "true" : "false";
  throw Error(cat(source, ": key '", key, "': got ", v.type_name(), ", expected a string, number or boolean"));
}

}  // namespace

std::vector<std::string> config_to_args(std::string_view text, const std::string& source,
                                        const std::vector<FlagInfo>& flags) {
  if (text.size() > kMaxConfigBytes)
    throw Error(cat(source, ": config is ", text.size(), " bytes, expected at most ", kMaxConfigBytes));
  nlohmann::json doc;
  int depth_seen = 0;
  auto depth_guard = [&](int depth, nlohmann::json::parse_event_t, nlohmann::json&) {
    depth_seen = depth > depth_seen ? depth : depth_seen;
    return depth <= kMaxDepth;
  };
  try {
    doc = nlohmann::json::parse(text.begin(), text.end(), depth_guard, /*allow_exceptions=*/true,
                                /*ignore_comments=*/true);
  } catch (const nlohmann::json::exception& e) {
    throw Error(cat(source, ": not valid JSON: ", e.what()));
  }
  if (depth_seen > kMaxDepth) throw Error(cat(source, ": nested deeper than ", kMaxDepth, " levels"));
  if (!doc.is_object()) throw Error(cat(source, ": expected a JSON object of flag names, got ", doc.type_name()));

  std::vector<std::string> names;
  for (const auto& f : flags) names.push_back(f.name);
  std::vector<std::string> args;
  for (const auto& [key, value] : doc.items()) {
    const FlagInfo* flag = nullptr;
    for (const auto& f : flags)
      if (f.name == key) flag = &f;
    if (!flag) {
      std::string alt = closest_name(key, names);
      throw Error(cat(source, ": unknown key '", key, "'", alt.empty() ? "" : cat("; did you mean '", alt, "'?")));
    }
    if (flag->is_flag) {
      if (!value.is_boolean()) throw Error(cat(source, ": key '", key, "': got ", value.type_name(), ", expected true or false"));
      args.push_back(value.get<bool>() ? "--" + key : "--no-" + key);
      continue;
    }
    if (value.is_array()) {
      if (value.empty()) throw Error(cat(source, ": key '", key, "': got an empty array, expected at least one value"));
      std::string joined;
      for (const auto& v : value) joined += (joined.empty() ? "" : ",") + scalar_token(v, source, key);
      args.push_back("--" + key);
      args.push_back(joined);
      continue;
    }
    args.push_back("--" + key);
    args.push_back(scalar_token(value, source, key));
  }
  return args;
}

}  // namespace matgat
