// One-shot subcommands of driftlabd. Each returns the process exit code: 0 success, 1 the
// request failed (bad track, ...), 2 usage error. Output goes to the given streams.
#ifndef DRIFTLAB_SERVER_COMMANDS_H_
#define DRIFTLAB_SERVER_COMMANDS_H_

#include <iosfwd>
#include <string>
#include <vector>

namespace driftlab {

// `driftlabd track info <file|name> [--json] [--step M]` and `driftlabd track list [--json]`.
int RunTrackCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);

// `driftlabd plan --track <file|name> [--ds M] [--out plan.csv] [--json]`. Exit code 0 when the
// solve converged, 3 when it did not (the best iterate is still written), 1 on bad input.
// `driftlabd surfaces [--json]`: the surface catalogue with each curve's peak and the planner's
// slip-ratio bounds on it.
int RunSurfacesCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);

int RunPlanCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);

// `driftlabd train --preset P --track T [--plan F] [--episodes N] [--stages M,P] [--out DIR]`.
int RunTrainCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);

// `driftlabd evaluate (--policy CKPT | --classical) --track T [--laps K] [--json]`.
int RunEvaluateCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);

// `driftlabd serve [--listen HOST:PORT] [--db FILE] ...`: the gRPC server, until SIGTERM/SIGINT.
int RunServeCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);

// `driftlabd worker --server ADDR --job ID`: one job of a cluster executor, on a node
// (server/worker_command.cc, docs/cluster.md).
int RunWorkerCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_COMMANDS_H_
