// matgat: train, evaluate, benchmark and inspect MAT-GAT / MAT policies on CPU.
#include <algorithm>
#include <cstdio>
#include <string>
#include <tuple>
#include <vector>

#include <nlohmann/json.hpp>

#include "apps/cli.h"
#include "apps/config_file.h"
#include "core/atomic_file.h"
#include "core/build_info.h"
#include "core/error.h"

namespace matgat {
namespace {

struct Registration {
  std::string parent;
  int order;
  AddCommandFn fn;
};
std::vector<Registration>& registry() {
  static std::vector<Registration> r;
  return r;
}

// Long names a subcommand accepts, for "did you mean" and for config files.
std::vector<FlagInfo> flags_of(const CLI::App& app) {
  std::vector<FlagInfo> out;
  for (const CLI::Option* o : app.get_options()) {
    for (const auto& n : o->get_lnames()) {
      if (n == "help" || n == "config" || n == "print-config") continue;
      out.push_back({n, o->get_expected_min() == 0});
    }
  }
  return out;
}

// The chain of subcommands named on the command line, deepest last.
const CLI::App* deepest_named(const CLI::App& root, const std::vector<std::string>& args) {
  const CLI::App* app = &root;
  for (const auto& a : args) {
    if (a.empty() || a[0] == '-') break;
    const CLI::App* sub = nullptr;
    for (const CLI::App* s : app->get_subcommands([](const CLI::App*) { return true; }))
      if (s->get_name() == a) sub = s;
    if (!sub) break;
    app = sub;
  }
  return app;
}

// "unknown flag '--evns' for 'matgat train'; did you mean '--envs'?" (or the same for a subcommand).
std::string explain_extra(const CLI::App& root, const std::vector<std::string>& args) {
  const CLI::App* app = deepest_named(root, args);
  std::vector<std::string> names;
  for (const auto& f : flags_of(*app)) names.push_back("--" + f.name);
  std::vector<std::string> subs;
  for (const CLI::App* s : app->get_subcommands([](const CLI::App*) { return true; })) subs.push_back(s->get_name());
  for (const auto& a : args) {
    if (a.rfind("--", 0) == 0) {
      const std::string flag = a.substr(0, a.find('='));
      if (std::find(names.begin(), names.end(), flag) != names.end() || flag == "--help" || flag == "--config" ||
          flag == "--print-config")
        continue;
      return cat("unknown flag '", flag, "' for '", app->get_name(), "'; did you mean '", closest_name(flag, names), "'?");
    }
  }
  for (const auto& a : args)
    if (!a.empty() && a[0] != '-' && std::find(subs.begin(), subs.end(), a) == subs.end() && !subs.empty())
      return cat("unknown command '", a, "' for '", app->get_name(), "'; did you mean '", closest_name(a, subs), "'?");
  return "";
}

// Splices `--config FILE` contents in front of the user's own flags for that subcommand.
std::vector<std::string> expand_config(const CLI::App& root, std::vector<std::string> args) {
  for (size_t i = 0; i < args.size(); ++i) {
    std::string file;
    size_t consumed = 0;
    if (args[i] == "--config" && i + 1 < args.size()) file = args[i + 1], consumed = 2;
    else if (args[i].rfind("--config=", 0) == 0) file = args[i].substr(9), consumed = 1;
    if (!consumed) continue;
    std::vector<std::string> head(args.begin(), args.begin() + static_cast<long>(i));
    const CLI::App* app = deepest_named(root, head);
    const auto from_file = config_to_args(read_file(file), file, flags_of(*app));
    // Subcommand names first, then file options, then the user's flags (later wins in CLI11).
    size_t first_flag = 0;
    while (first_flag < head.size() && !head[first_flag].empty() && head[first_flag][0] != '-') ++first_flag;
    std::vector<std::string> out(head.begin(), head.begin() + static_cast<long>(first_flag));
    out.insert(out.end(), from_file.begin(), from_file.end());
    out.insert(out.end(), head.begin() + static_cast<long>(first_flag), head.end());
    out.insert(out.end(), args.begin() + static_cast<long>(i + consumed), args.end());
    return out;
  }
  return args;
}

}  // namespace

CommandRegistrar::CommandRegistrar(const char* parent, int order, AddCommandFn fn) {
  registry().push_back({parent, order, fn});
}

int run_main(int argc, char** argv) {
  CLI::App root{"matgat: MAT-GAT and MAT trained by PPO on CPU, with built-in simulators", "matgat"};
  root.set_version_flag("--version", std::string("matgat ") + MATGAT_VERSION);
  root.require_subcommand(1);
  root.option_defaults()->always_capture_default();
  root.get_formatter()->column_width(36);

  // Root commands first, then nested ones, each in declared order.
  auto regs = registry();
  std::stable_sort(regs.begin(), regs.end(), [](const Registration& a, const Registration& b) {
    return std::make_tuple(a.parent.size(), a.order) < std::make_tuple(b.parent.size(), b.order);
  });
  CommandTable table;
  for (const auto& r : regs) {
    CLI::App* parent = r.parent.empty() ? &root : root.get_subcommand(r.parent);
    r.fn(*parent, table);
  }

  std::vector<std::string> args(argv + 1, argv + argc);
  // A misspelt subcommand: name the closest one (CLI11 would only say one is required).
  {
    const CLI::App* app = deepest_named(root, args);
    size_t depth = 0;
    for (const CLI::App* a = app; a != &root; a = a->get_parent()) ++depth;
    std::vector<std::string> subs;
    for (const CLI::App* s : app->get_subcommands([](const CLI::App*) { return true; })) subs.push_back(s->get_name());
    if (!subs.empty() && depth < args.size() && !args[depth].empty() && args[depth][0] != '-') {
      std::fprintf(stderr, "matgat: error: unknown command '%s' for '%s'; did you mean '%s'?\n", args[depth].c_str(),
                   app->get_name().c_str(), closest_name(args[depth], subs).c_str());
      return 2;
    }
  }
  try {
    args = expand_config(root, args);
    std::vector<std::string> rev(args.rbegin(), args.rend());
    root.parse(rev);
  } catch (const CLI::ExtrasError& e) {
    const std::string why = explain_extra(root, args);
    std::fprintf(stderr, "matgat: error: %s\n", why.empty() ? e.what() : why.c_str());
    return 2;
  } catch (const CLI::ParseError& e) {
    return root.exit(e);
  }
  // Run the deepest chosen subcommand that has an action.
  const CLI::App* leaf = &root;
  for (;;) {
    const auto chosen = leaf->get_subcommands();
    if (chosen.empty()) break;
    leaf = chosen.front();
  }
  const auto it = table.run.find(leaf);
  if (it == table.run.end()) {
    std::fprintf(stderr, "%s", leaf->help().c_str());
    return 2;
  }
  return it->second();
}

CLI::Option* add_bool_flag(CLI::App& app, const std::string& name, bool& value, const std::string& help) {
  return app.add_flag("--" + name + ",!--no-" + name, value, help + (value ? " [default: on]" : " [default: off]"));
}

void add_config_options(CLI::App& app, bool& print_config) {
  app.add_option("--config", "JSON file of flag values (keys are flag names); command-line flags win");
  app.add_flag("--print-config", print_config, "Print the fully resolved options as JSON and exit");
}

std::string resolved_config_json(const CLI::App& app) {
  nlohmann::ordered_json out = nlohmann::ordered_json::object();
  for (const CLI::Option* o : app.get_options()) {
    const auto& ln = o->get_lnames();
    if (ln.empty() || ln[0] == "help" || ln[0] == "config" || ln[0] == "print-config") continue;
    if (o->get_expected_min() == 0) {
      out[ln[0]] = o->as<bool>();
      continue;
    }
    const std::string raw = o->count() ? o->reduced_results().back() : o->get_default_str();
    char* end = nullptr;
    const double num = std::strtod(raw.c_str(), &end);
    if (!raw.empty() && end && *end == '\0' && raw.find_first_not_of("+-0123456789.eE") == std::string::npos)
      out[ln[0]] = raw.find_first_of(".eE") == std::string::npos ? nlohmann::ordered_json(std::stoll(raw))
                                                                 : nlohmann::ordered_json(num);
    else
      out[ln[0]] = raw;
  }
  return out.dump(2) + "\n";
}

int not_built_yet(const std::string& command, const std::string& issue) {
  std::fprintf(stderr, "matgat: '%s' is not built yet (%s)\n", command.c_str(), issue.c_str());
  return 3;
}

}  // namespace matgat

int main(int argc, char** argv) {
  try {
    return matgat::run_main(argc, argv);
  } catch (const matgat::Error& e) {
    std::fprintf(stderr, "matgat: error: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "matgat: internal error: %s\n", e.what());
    return 70;
  }
}
