// Subcommands whose parts have not landed yet. Each answers "not built yet" with the issue that
// builds it, and keeps its --help so the command line is stable. Replace an entry with the real
// command when its issue lands.
#include "apps/cli.h"

namespace matgat {
namespace {

[[maybe_unused]] void add_placeholder(CLI::App& root, CommandTable& table, const char* name, const char* help, const char* issue) {
  CLI::App* cmd = root.add_subcommand(name, help);
  cmd->allow_extras();
  table.run[cmd] = [name, issue] { return not_built_yet(std::string("matgat ") + name, issue); };
}

}  // namespace
}  // namespace matgat

