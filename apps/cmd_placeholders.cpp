// Subcommands whose parts have not landed yet. Each answers "not built yet" with the issue that
// builds it, and keeps its --help so the command line is stable. Replace an entry with the real
// command when its issue lands.
#include "apps/cli.h"

namespace matgat {
namespace {

void add_placeholder(CLI::App& root, CommandTable& table, const char* name, const char* help, const char* issue) {
  CLI::App* cmd = root.add_subcommand(name, help);
  cmd->allow_extras();
  table.run[cmd] = [name, issue] { return not_built_yet(std::string("matgat ") + name, issue); };
}

void add_train(CLI::App& r, CommandTable& t) {
  add_placeholder(r, t, "train", "Train MAT-GAT or MAT by PPO on a built-in simulator", "the trainer, issue 7");
}
void add_eval(CLI::App& r, CommandTable& t) {
  add_placeholder(r, t, "eval", "Evaluate a checkpoint (win rate / return with a confidence interval)", "the trainer, issue 7");
}

}  // namespace
}  // namespace matgat

MATGAT_COMMAND("", 10, matgat::add_train);
MATGAT_COMMAND("", 20, matgat::add_eval);
