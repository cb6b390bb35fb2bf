// driftlabd: the driftlab server binary: `serve` runs the gRPC server; one-shot subcommands
// make the same work usable from scripts and batch schedulers without a server.
#include <iostream>
#include <string>
#include <vector>

#include "server/build_info.h"
#include "server/commands.h"

namespace {

constexpr const char* kUsage =
    "usage: driftlabd <command> [args]\n"
    "commands:\n"
    "  serve [--listen 127.0.0.1:50051] [--db var/driftlab.db]   the gRPC server (see serve "
    "--help)\n"
    "  worker --server HOST:PORT --job ID           one job of a cluster executor, on a node\n"
    "  track info <file|name> [--json] [--step M]   length, closure, widths, curvature, smoothing\n"
    "  track list [--json]                          built-in track names\n"
    "  surfaces [--json]                            the tyre-road surfaces and their curves\n"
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
  if (cmd == "serve") return driftlab::RunServeCommand(args, std::cout, std::cerr);
  if (cmd == "worker") return driftlab::RunWorkerCommand(args, std::cout, std::cerr);
  if (cmd == "track") return driftlab::RunTrackCommand(args, std::cout, std::cerr);
  if (cmd == "surfaces") return driftlab::RunSurfacesCommand(args, std::cout, std::cerr);
  if (cmd == "plan") return driftlab::RunPlanCommand(args, std::cout, std::cerr);
  if (cmd == "train") return driftlab::RunTrainCommand(args, std::cout, std::cerr);
  if (cmd == "evaluate") return driftlab::RunEvaluateCommand(args, std::cout, std::cerr);
  if (cmd == "version") {
    std::cout << "driftlabd " << driftlab::kDriftlabVersion << " (" << driftlab::kDriftlabBuild
              << ")\n";
    return 0;
  }
  std::cerr << "driftlabd: unknown command '" << cmd << "'\n" << kUsage;
  return 2;
}
