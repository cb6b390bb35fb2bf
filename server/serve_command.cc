// `driftlabd serve`: the long-running gRPC server on the embedded SQLite store.
#include <algorithm>
#include <chrono>
#include <csignal>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <memory>
#include <ostream>
#include <thread>

#include "server/auth.h"
#include "server/commands.h"
#include "server/service.h"
#include "server/signals.h"
#include "server/sqlite_store.h"

namespace driftlab {
namespace {

constexpr const char* kServeUsage =
    "usage: driftlabd serve [--listen HOST:PORT] [--db FILE] [--data-dir DIR] [--workers N]\n"
    "       [--queue-limit N] [--max-sessions N] [--session-idle-timeout S] [--grace S]\n"
    "       [--step-threads N] [--tls-cert FILE --tls-key FILE [--tls-client-ca FILE]]\n"
    "       [--auth-tokens FILE] [--max-queued-per-principal N]\n"
    "       [--max-sessions-per-principal N] [--insecure]\n"
    "       [--executor local|slurm --advertise HOST:PORT [--shared-dir DIR]\n"
    "        [--slurm-partition P] [--slurm-account A] [--slurm-option ARG]...\n"
    "        [--worker-command PATH] [--worker-heartbeat S] [--worker-timeout S]\n"
    "        [--slurm-poll S] [--worker-ca FILE] [--worker-tls-name NAME]]\n"
    "  --listen                127.0.0.1:50051 (loopback; port 0 picks a free port)\n"
    "  --db                    var/driftlab.db (SQLite, created with its directory)\n"
    "  --data-dir              the db's directory; checkpoints go to DIR/runs/<run id>/\n"
    "  --workers               1 job at a time; --queue-limit 16 queued jobs at most\n"
    "  --max-sessions          64 open simulator sessions; --session-idle-timeout 600 s\n"
    "  --grace                 10 s for running jobs to stop on SIGTERM/SIGINT\n"
    "  --step-threads          threads beside the handler that step a large Step batch\n"
    "                          (default: one per core but one; 0: the handler alone)\n"
    "  --tls-cert, --tls-key   PEM certificate chain and key: serve TLS\n"
    "  --tls-client-ca         PEM CA: clients must show a certificate it signed (mutual TLS)\n"
    "  --auth-tokens           lines 'name token scope' (read, run or admin): every call needs\n"
    "                          'authorization: Bearer TOKEN' (docs/deploy.md)\n"
    "  --max-queued-per-principal, --max-sessions-per-principal\n"
    "                          quotas of one principal (default: the server's limits; with\n"
    "                          --auth-tokens half of them)\n"
    "  --insecure              allow a non-loopback --listen without TLS and tokens (refused\n"
    "                          otherwise: exit 2)\n"
    "  --executor              local: jobs run in --workers threads here (default); slurm: each\n"
    "                          job is a batch job running 'driftlabd worker' (docs/cluster.md);\n"
    "                          --workers is then how many may be submitted at once (256)\n"
    "  --advertise             the address at which the nodes reach this server\n"
    "  --shared-dir            a directory every node sees at the same path: checkpoints,\n"
    "                          batch output, worker tokens (default DATA-DIR/shared)\n"
    "  --slurm-partition, --slurm-account, --slurm-option ARG (repeatable): passed to sbatch\n"
    "  --worker-command        driftlabd on the nodes (default: this executable)\n"
    "  --worker-heartbeat      5 s between a worker's reports at the latest; --worker-timeout\n"
    "                          30 s of silence from a running worker marks its job interrupted\n"
    "  --slurm-poll            2 s between squeue calls\n"
    "  --worker-ca             with TLS: the CA file the workers verify this server with;\n"
    "                          --worker-tls-name the name they expect (default: --advertise's "
    "host)\n"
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
  std::string db = "var/driftlab.db", data_dir, tokens_file;
  double grace_s = 10.0;
  bool workers_given = false;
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
      if (!number(1, 4096)) return 2;
      options.jobs.workers = static_cast<int>(v);
      workers_given = true;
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
    } else if (a == "--tls-cert" && has) {
      options.tls_cert_file = args[++i];
    } else if (a == "--tls-key" && has) {
      options.tls_key_file = args[++i];
    } else if (a == "--tls-client-ca" && has) {
      options.tls_client_ca_file = args[++i];
    } else if (a == "--auth-tokens" && has) {
      tokens_file = args[++i];
    } else if (a == "--insecure") {
      options.insecure = true;
    } else if (a == "--executor" && has) {
      options.executor = args[++i];
    } else if (a == "--advertise" && has) {
      options.slurm.advertise = args[++i];
    } else if (a == "--shared-dir" && has) {
      options.slurm.shared_dir = args[++i];
    } else if (a == "--slurm-partition" && has) {
      options.slurm.partition = args[++i];
    } else if (a == "--slurm-account" && has) {
      options.slurm.account = args[++i];
    } else if (a == "--slurm-option" && has) {
      options.slurm.sbatch_options.push_back(args[++i]);
    } else if (a.rfind("--slurm-option=", 0) == 0) {
      options.slurm.sbatch_options.push_back(a.substr(std::string("--slurm-option=").size()));
    } else if (a == "--worker-command" && has) {
      options.slurm.worker_command = args[++i];
    } else if (a == "--worker-heartbeat") {
      if (!number(0.05, 3600)) return 2;
      options.slurm.heartbeat_s = v;
    } else if (a == "--worker-timeout") {
      if (!number(0.1, 86400)) return 2;
      options.slurm.heartbeat_timeout_s = v;
    } else if (a == "--slurm-poll") {
      if (!number(0.05, 600)) return 2;
      options.slurm.poll_s = v;
    } else if (a == "--worker-ca" && has) {
      options.slurm.worker_ca_file = args[++i];
    } else if (a == "--worker-tls-name" && has) {
      options.slurm.tls_server_name = args[++i];
    } else if (a == "--max-queued-per-principal") {
      if (!number(1, 100000)) return 2;
      options.jobs.max_queued_per_principal = static_cast<int>(v);
    } else if (a == "--max-sessions-per-principal") {
      if (!number(1, 100000)) return 2;
      options.sessions.max_sessions_per_principal = static_cast<int>(v);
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
  if (options.executor == "slurm") {
    if (!workers_given) options.jobs.workers = 256;
    if (options.slurm.shared_dir.empty()) {
      options.slurm.shared_dir = (std::filesystem::path(options.data_dir) / "shared").string();
    }
    options.slurm.shared_dir = std::filesystem::absolute(options.slurm.shared_dir).string();
  }
  if (!tokens_file.empty()) {
    std::string warning;
    StatusOr<TokenTable> tokens = TokenTable::Load(tokens_file, &warning);
    if (!tokens.ok()) {
      err << "driftlabd serve: --auth-tokens: " << tokens.status().message() << "\n";
      return 2;
    }
    if (!warning.empty()) err << "driftlabd serve: warning: " << warning << "\n";
    options.tokens = std::make_shared<const TokenTable>(std::move(tokens).value());
  }
  // With tokens, one principal gets half the queue and half the sessions unless told otherwise.
  if (options.tokens && options.jobs.max_queued_per_principal == 0) {
    options.jobs.max_queued_per_principal = std::max(1, options.jobs.queue_limit / 2);
  }
  if (options.tokens && options.sessions.max_sessions_per_principal == 0) {
    options.sessions.max_sessions_per_principal = std::max(1, options.sessions.max_sessions / 2);
  }
  if (Status valid = options.IsValid(); !valid.ok()) {
    err << "driftlabd serve: " << valid.message() << "\n";
    return 2;
  }
  if (!options.tls_cert_file.empty()) {
    StatusOr<TlsFiles> tls =
        LoadTlsFiles(options.tls_cert_file, options.tls_key_file, options.tls_client_ca_file);
    if (!tls.ok()) {
      err << "driftlabd serve: " << tls.status().message() << "\n";
      return 2;
    }
  }
  if (!IsLoopbackListen(options.listen) && (options.tls_cert_file.empty() || !options.tokens)) {
    err << "driftlabd serve: warning: --insecure: " << options.listen << " is served without "
        << (options.tls_cert_file.empty() ? "TLS" : "tokens")
        << (options.tls_cert_file.empty() && !options.tokens ? " and tokens" : "")
        << "; anyone who reaches it can run jobs and read every result\n";
  }
  const std::atomic<bool>* stop = InstallCancelOnSignal();
  // A child (sbatch) that exits before reading its stdin must not take the server with it.
  std::signal(SIGPIPE, SIG_IGN);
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
  err << "driftlabd: serving on " << host << ":" << (*server)->port() << " (db " << db
      << (options.tls_cert_file.empty() ? "" : ", TLS")
      << (options.tls_client_ca_file.empty() ? "" : " with client certificates")
      << (options.tokens ? ", " + std::to_string(options.tokens->size()) + " token(s)" : "")
      << (options.executor == "slurm" ? ", Slurm executor advertising " + options.slurm.advertise
                                      : "")
      << ")" << std::endl;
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
