// `driftlabd serve`: the long-running gRPC server on the embedded SQLite store.
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <ostream>
#include <thread>

#include "server/commands.h"
#include "server/service.h"
#include "server/signals.h"
#include "server/sqlite_store.h"

namespace driftlab {
namespace {

constexpr const char* kServeUsage =
    "usage: driftlabd serve [--listen HOST:PORT] [--db FILE] [--data-dir DIR] [--workers N]\n"
    "       [--queue-limit N] [--max-sessions N] [--session-idle-timeout S] [--grace S]\n"
    "       [--step-threads N]\n"
    "  --listen                127.0.0.1:50051 (loopback; port 0 picks a free port)\n"
    "  --db                    var/driftlab.db (SQLite, created with its directory)\n"
    "  --data-dir              the db's directory; checkpoints go to DIR/runs/<run id>/\n"
    "  --workers               1 job at a time; --queue-limit 16 queued jobs at most\n"
    "  --max-sessions          64 open simulator sessions; --session-idle-timeout 600 s\n"
    "  --grace                 10 s for running jobs to stop on SIGTERM/SIGINT\n"
    "  --step-threads          threads beside the handler that step a large Step batch\n"
    "                          (default: one per core but one; 0: the handler alone)\n"
    "prints 'driftlabd: serving on HOST:PORT' on stderr when ready; exit 0 after a clean\n"
    "shutdown, 1 when it cannot start, 2 on a usage error\n";

bool ParseNumber(const std::string& s, double lo, double hi, double* v) {
  char* end = nullptr;
  *v = std::strtod(s.c_str(), &end);
  return !s.empty() && *end == '\0' && *v >= lo && *v <= hi;
}

}  // namespace

int RunServeCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err) {
  ServerOptions options;
  std::string db = "var/driftlab.db", data_dir;
  double grace_s = 10.0;
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has = i + 1 < args.size();
    double v = 0;
    auto number = [&](double lo, double hi) {
      if (!has || !ParseNumber(args[i + 1], lo, hi, &v)) {
        err << "driftlabd serve: " << a << " needs a number in [" << lo << ", " << hi << "]\n"
            << kServeUsage;
        return false;
      }
      ++i;
      return true;
    };
    if (a == "--listen" && has) {
      options.listen = args[++i];
    } else if (a == "--db" && has) {
      db = args[++i];
    } else if (a == "--data-dir" && has) {
      data_dir = args[++i];
    } else if (a == "--workers") {
      if (!number(1, 64)) return 2;
      options.jobs.workers = static_cast<int>(v);
    } else if (a == "--queue-limit") {
      if (!number(0, 100000)) return 2;
      options.jobs.queue_limit = static_cast<int>(v);
    } else if (a == "--max-sessions") {
      if (!number(1, 100000)) return 2;
      options.sessions.max_sessions = static_cast<int>(v);
    } else if (a == "--session-idle-timeout") {
      if (!number(0.01, 1e9)) return 2;
      options.sessions.idle_timeout_s = v;
    } else if (a == "--step-threads") {
      if (!number(0, 256)) return 2;
      options.sessions.step_threads = static_cast<int>(v);
    } else if (a == "--grace") {
      if (!number(0, 3600)) return 2;
      grace_s = v;
    } else if (a == "--help" || a == "-h") {
      out << kServeUsage;
      return 0;
    } else {
      err << "driftlabd serve: unknown or incomplete argument '" << a << "'\n" << kServeUsage;
      return 2;
    }
  }
  options.data_dir = data_dir.empty() ? std::filesystem::path(db).parent_path().string() : data_dir;
  if (options.data_dir.empty()) options.data_dir = ".";
  const std::atomic<bool>* stop = InstallCancelOnSignal();
  StatusOr<std::unique_ptr<SqliteStore>> store = SqliteStore::Open(db);
  if (!store.ok()) {
    err << "driftlabd serve: " << store.status().message() << "\n";
    return 1;
  }
  StatusOr<std::unique_ptr<DriftlabServer>> server = DriftlabServer::Start(store->get(), options);
  if (!server.ok()) {
    err << "driftlabd serve: " << server.status().message() << "\n";
    return 1;
  }
  const std::string host = options.listen.substr(0, options.listen.rfind(':'));
  err << "driftlabd: serving on " << host << ":" << (*server)->port() << " (db " << db << ")"
      << std::endl;
  while (!stop->load()) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  err << "driftlabd: shutting down (grace " << grace_s << " s)" << std::endl;
  const int interrupted = (*server)->Shutdown(grace_s);
  err << "driftlabd: stopped"
      << (interrupted ? ", " + std::to_string(interrupted) + " job(s) interrupted" : "")
      << std::endl;
  const Status flushed = (*store)->Flush();
  if (!flushed.ok()) err << "driftlabd serve: " << flushed.message() << "\n";
  // A job body past its grace period still runs: leave without waiting for it. Everything it
  // reported before the shutdown is committed (the flush above).
  if ((*server)->has_stragglers()) std::_Exit(flushed.ok() ? 0 : 1);
  return flushed.ok() ? 0 : 1;
}

}  // namespace driftlab
