// How `matgat` subcommands are declared. Each apps/cmd_*.cpp registers itself with
// MATGAT_COMMAND(parent, order, fn); fn adds its CLI11 subcommand under `parent` ("" = the root,
// "bench" = under `matgat bench`) and says what runs when it is chosen.
#pragma once

#include <CLI/CLI.hpp>

#include <functional>
#include <map>
#include <string>

namespace matgat {

struct CommandTable {
  std::map<const CLI::App*, std::function<int()>> run;  // leaf subcommand -> its action
};

using AddCommandFn = void (*)(CLI::App& parent, CommandTable& table);

struct CommandRegistrar {
  CommandRegistrar(const char* parent, int order, AddCommandFn fn);
};

// Every --x flag also gets --no-x; the default is shown in --help.
CLI::Option* add_bool_flag(CLI::App& app, const std::string& name, bool& value, const std::string& help);

// Adds --config FILE and --print-config to a subcommand; --print-config makes the command print
// the fully resolved options as JSON instead of running.
void add_config_options(CLI::App& app, bool& print_config);

// The resolved options of a subcommand as a JSON object (flag names without dashes).
std::string resolved_config_json(const CLI::App& app);

// Exit code for "this subcommand exists but its part is not built yet".
int not_built_yet(const std::string& command, const std::string& issue);

}  // namespace matgat

#define MATGAT_COMMAND_CAT2(a, b) a##b
#define MATGAT_COMMAND_CAT(a, b) MATGAT_COMMAND_CAT2(a, b)
#define MATGAT_COMMAND(parent, order, fn) \
  static const ::matgat::CommandRegistrar MATGAT_COMMAND_CAT(matgat_command_, __LINE__)(parent, order, fn)
