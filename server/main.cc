// driftlabd: the driftlab server binary. One-shot subcommands make it usable from scripts and
// batch schedulers; `serve` (the gRPC server) comes with the server issue.
#include <iostream>
#include <string>
#include <vector>

#include "server/commands.h"

namespace {

constexpr const char* kUsage =
    "usage: driftlabd <command> [args]\n"
    "commands:\n"
    "  track info <file|name> [--json] [--step M]   length, closure, widths, curvature, smoothing\n"
    "  track list [--json]                          built-in track names\n"
    "  plan --track <file|name> [--ds M] [--out plan.csv] [--json]\n"
    "                                               minimum-lap-time plan (see plan --help)\n"
    "  train --preset P --track T [--episodes N] [--out DIR]   SAC training (see train --help)\n"
    "  evaluate (--policy CKPT | --classical) --track T [--laps K] [--json]\n"
    "                                               the paper's results columns\n"
    "  version                                      print the version\n";

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  if (args.empty() || args[0] == "help" || args[0] == "--help" || args[0] == "-h") {
    (args.empty() ? std::cerr : std::cout) << kUsage;
    return args.empty() ? 2 : 0;
  }
  const std::string cmd = args[0];
  args.erase(args.begin());
  if (cmd == "track") return driftlab::RunTrackCommand(args, std::cout, std::cerr);
  if (cmd == "plan") return driftlab::RunPlanCommand(args, std::cout, std::cerr);
  if (cmd == "train") return driftlab::RunTrainCommand(args, std::cout, std::cerr);
  if (cmd == "evaluate") return driftlab::RunEvaluateCommand(args, std::cout, std::cerr);
  if (cmd == "version") {
    std::cout << "driftlabd " << DRIFTLAB_VERSION << "\n";
    return 0;
  }
  std::cerr << "driftlabd: unknown command '" << cmd << "'\n" << kUsage;
  return 2;
}
