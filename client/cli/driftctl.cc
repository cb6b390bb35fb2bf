// driftctl: the command-line client of a driftlab server. Knows only the proto
// (proto/driftlab/v1/driftlab.proto).
//
// Exit codes: 0 success; 1 the server refused the request (the message says why); 2 usage;
// 3 the job ended failed, cancelled or interrupted; 4 the server is unreachable.
#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "driftlab/v1/driftlab.grpc.pb.h"

namespace {

namespace pb = ::driftlab::v1;

constexpr const char* kUsage = R"(usage: driftctl [--server HOST:PORT] [--json] <command> [args]
  plan --track T [--csv FILE] [--ds M] [--mu MU] [--margin M] [--experiment E] [--request-id ID] [--detach]
  train --preset P --track T [--episodes N] [--stages M,P] [--seed S] [--plan-id N] [--until-lap] [--detach]
  evaluate (--run N | --classical) --track T [--laps K] [--plan-id N | --centreline] [--detach]
  jobs list [--kind K] [--state S] [--experiment E] | jobs show ID | jobs watch ID [--after N] | jobs cancel ID
  laps list [--track T] [--method M] [--run N] [--max-time S] [--completed] | laps show ID
  laps export ID [--out FILE]          the lap's per-step trace as CSV
  runs list [--experiment E] [--kind K] | runs compare ID ID...
  tracks                               built-in tracks
  sim --track T [--envs N] [--seed S] [--plan-id N] [--classical-env] [--auto-reset] [--random-start]
                                       a session stepped from stdin: one line per step with
                                       envs x 2 numbers (steer throttle ...), or "reset"; prints
                                       one JSON line per step
  info                                 server version, build, limits
The server comes from --server, else $DRIFTLAB_SERVER, else 127.0.0.1:50051. plan, train and
evaluate wait for the job with a progress bar unless --detach (then they print the job).
Exit codes: 0 ok, 1 refused by the server, 2 usage, 3 job failed/cancelled/interrupted,
4 server unreachable.
)";

struct Usage {
  std::string message;
};

// Arguments after the command: flags with values and positionals.
class Args {
 public:
  Args(const std::vector<std::string>& a, const std::vector<std::string>& switches) {
    for (size_t i = 0; i < a.size(); ++i) {
      if (a[i].rfind("--", 0) == 0) {
        const std::string name = a[i].substr(2);
        bool is_switch = false;
        for (const std::string& s : switches) is_switch |= s == name;
        if (is_switch) {
          flags_[name] = "1";
        } else if (i + 1 < a.size()) {
          flags_[name] = a[++i];
        } else {
          throw Usage{"--" + name + " needs a value"};
        }
      } else {
        pos_.push_back(a[i]);
      }
    }
  }
  bool has(const std::string& k) const { return flags_.count(k) > 0; }
  std::string str(const std::string& k, const std::string& def = "") {
    used_.push_back(k);
    auto it = flags_.find(k);
    return it == flags_.end() ? def : it->second;
  }
  std::string required(const std::string& k) {
    if (!has(k)) throw Usage{"--" + k + " is required"};
    return str(k);
  }
  double num(const std::string& k, double def = 0) {
    if (!has(k)) return def;
    const std::string v = str(k);
    char* end = nullptr;
    const double d = std::strtod(v.c_str(), &end);
    if (v.empty() || *end != '\0') throw Usage{"--" + k + " needs a number, not '" + v + "'"};
    return d;
  }
  long long integer(const std::string& k, long long def = 0) {
    const double d = num(k, static_cast<double>(def));
    if (d != std::floor(d)) throw Usage{"--" + k + " needs a whole number"};
    return static_cast<long long>(d);
  }
  const std::vector<std::string>& positional() const { return pos_; }
  // Refuses flags that no one read.
  void Done() const {
    for (const auto& [k, v] : flags_) {
      bool used = false;
      for (const std::string& u : used_) used |= u == k;
      if (!used) throw Usage{"unknown option --" + k};
    }
  }

 private:
  std::map<std::string, std::string> flags_;
  std::vector<std::string> pos_;
  std::vector<std::string> used_;
};

std::string Json(const google::protobuf::Message& m) {
  std::string out;
  google::protobuf::util::JsonPrintOptions o;
  o.preserve_proto_field_names = true;
  o.always_print_primitive_fields = true;
  (void)google::protobuf::util::MessageToJsonString(m, &out, o);
  return out;
}

std::string StateName(pb::JobState s) {
  std::string n = pb::JobState_Name(s);
  n = n.substr(std::string("JOB_STATE_").size());
  for (char& c : n) c = static_cast<char>(std::tolower(c));
  return n;
}
std::string KindName(pb::JobKind k) {
  std::string n = pb::JobKind_Name(k).substr(std::string("JOB_KIND_").size());
  for (char& c : n) c = static_cast<char>(std::tolower(c));
  return n;
}
bool Ended(const pb::Job& j) {
  return j.state() == pb::JOB_STATE_SUCCEEDED || j.state() == pb::JOB_STATE_FAILED ||
         j.state() == pb::JOB_STATE_CANCELLED || j.state() == pb::JOB_STATE_INTERRUPTED;
}

class Cli {
 public:
  Cli(const std::string& target, bool json) : json_(json) {
    grpc::ChannelArguments args;
    args.SetMaxReceiveMessageSize(64 << 20);
    args.SetMaxSendMessageSize(64 << 20);
    channel_ = grpc::CreateCustomChannel(target, grpc::InsecureChannelCredentials(), args);
    jobs_ = pb::Jobs::NewStub(channel_);
    sim_ = pb::Sim::NewStub(channel_);
    query_ = pb::Query::NewStub(channel_);
    target_ = target;
  }

  int Run(const std::string& cmd, const std::vector<std::string>& rest) {
    if (cmd == "plan") return Plan(rest);
    if (cmd == "train") return Train(rest);
    if (cmd == "evaluate") return Evaluate(rest);
    if (cmd == "jobs") return Jobs(rest);
    if (cmd == "laps") return Laps(rest);
    if (cmd == "runs") return Runs(rest);
    if (cmd == "tracks") return Tracks(rest);
    if (cmd == "sim") return Sim(rest);
    if (cmd == "info") return Info(rest);
    throw Usage{"unknown command '" + cmd + "'"};
  }

 private:
  // Calls a unary RPC with a deadline; on failure prints the status and returns its exit code.
  template <typename Req, typename Resp, typename Fn>
  int Call(Fn fn, const Req& req, Resp* resp, double timeout_s = 60) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() +
                     std::chrono::milliseconds(static_cast<int64_t>(timeout_s * 1000)));
    grpc::Status st = fn(&ctx, req, resp);
    return Failed(st);
  }
  int Failed(const grpc::Status& st) {
    if (st.ok()) return 0;
    const bool unreachable = st.error_code() == grpc::StatusCode::UNAVAILABLE ||
                             st.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED;
    static const char* kNames[] = {"OK", "CANCELLED", "UNKNOWN", "INVALID_ARGUMENT",
                                   "DEADLINE_EXCEEDED", "NOT_FOUND", "ALREADY_EXISTS",
                                   "PERMISSION_DENIED", "RESOURCE_EXHAUSTED", "FAILED_PRECONDITION",
                                   "ABORTED", "OUT_OF_RANGE", "UNIMPLEMENTED", "INTERNAL",
                                   "UNAVAILABLE", "DATA_LOSS", "UNAUTHENTICATED"};
    const int code = st.error_code();
    std::cerr << "driftctl: " << (code >= 0 && code <= 16 ? kNames[code] : "ERROR") << ": "
              << st.error_message();
    if (unreachable) std::cerr << " (server " << target_ << ")";
    std::cerr << "\n";
    return unreachable ? 4 : 1;
  }

  static void Track(Args& a, pb::TrackSource* t) {
    if (a.has("csv")) {
      const std::string path = a.str("csv");
      std::ifstream in(path);
      if (!in) throw Usage{"--csv: cannot read " + path};
      std::stringstream ss;
      ss << in.rdbuf();
      t->set_csv(ss.str());
      t->set_csv_name(a.str("track", path));
    } else {
      t->set_name(a.required("track"));
    }
  }

  // Prints a submitted job, or waits for it with a progress bar and prints its end.
  int Submitted(const pb::Job& job, bool detach) {
    if (detach) {
      if (json_) {
        std::cout << Json(job) << "\n";
      } else {
        std::cout << job.id() << "\n";
      }
      return 0;
    }
    return Watch(job.id(), 0, /*print_events=*/false);
  }

  int Watch(const std::string& id, int64_t after, bool print_events) {
    const bool tty = isatty(STDERR_FILENO);
    pb::Job last;
    int64_t seq = after;
    for (int attempt = 0;; ++attempt) {
      grpc::ClientContext ctx;
      pb::WatchJobRequest req;
      req.set_job_id(id);
      req.set_after_sequence(seq);
      auto reader = jobs_->WatchJob(&ctx, req);
      pb::JobEvent e;
      while (reader->Read(&e)) {
        seq = e.sequence();
        attempt = 0;
        if (print_events && json_) std::cout << Json(e) << std::endl;
        if (!e.has_job()) continue;
        last = e.job();
        if (print_events && !json_) {
          std::cout << "#" << e.sequence() << " " << StateName(last.state()) << " "
                    << std::fixed << std::setprecision(0) << 100 * last.progress() << "% "
                    << last.progress_text() << std::defaultfloat << std::endl;
        } else if (!print_events && tty) {
          const int width = 30, filled = static_cast<int>(last.progress() * width + 0.5);
          std::cerr << "\r[" << std::string(filled, '#') << std::string(width - filled, '.')
                    << "] " << std::setw(3) << static_cast<int>(100 * last.progress() + 0.5)
                    << "% " << last.progress_text().substr(0, 60) << "\033[K" << std::flush;
        }
      }
      grpc::Status st = reader->Finish();
      if (st.ok()) break;
      // A dropped stream resumes after the last event seen.
      if (st.error_code() == grpc::StatusCode::UNAVAILABLE && attempt < 50) {
        usleep(200000);
        continue;
      }
      if (tty && !print_events) std::cerr << "\n";
      return Failed(st);
    }
    if (tty && !print_events) std::cerr << "\n";
    // The final state (a watcher may join after the end).
    pb::GetJobRequest g;
    g.set_job_id(id);
    if (int rc = Call([&](auto* c, auto& r, auto* o) { return jobs_->GetJob(c, r, o); }, g, &last)) return rc;
    if (!print_events) PrintJob(last);
    if (last.state() == pb::JOB_STATE_SUCCEEDED) return 0;
    if (!json_) std::cerr << "driftctl: job " << id << " " << StateName(last.state()) << ": " << last.error() << "\n";
    return 3;
  }

  void PrintJob(const pb::Job& j) {
    if (json_) {
      std::cout << Json(j) << "\n";
      return;
    }
    std::cout << j.id() << "  " << KindName(j.kind()) << "  " << StateName(j.state()) << "  run "
              << j.run_id() << "  " << j.progress_text();
    if (j.plan_id()) std::cout << "  plan " << j.plan_id();
    if (j.lap_time_s() > 0) std::cout << "  lap " << std::fixed << std::setprecision(3) << j.lap_time_s() << " s" << std::defaultfloat;
    if (j.lap_ids_size()) std::cout << "  laps " << j.lap_ids_size();
    if (j.has_checkpoint()) std::cout << "  checkpoint";
    if (!j.error().empty()) std::cout << "  error: " << j.error();
    std::cout << "\n";
  }

  // The flags every submit takes (--experiment, --request-id, --detach), then the submit itself
  // and, unless detached, the watch.
  template <typename Req, typename Fn>
  int Submit(Args& a, Req& r, Fn submit) {
    r.set_experiment(a.str("experiment"));
    r.set_request_id(a.str("request-id"));
    const bool detach = a.has("detach");
    a.str("detach");
    a.Done();
    pb::Job job;
    if (int rc = Call(submit, r, &job)) return rc;
    return Submitted(job, detach);
  }

  // --kind plan|train|evaluate, when given.
  static bool Kind(Args& a, pb::JobKind* kind) {
    if (!a.has("kind")) return false;
    std::string n = a.str("kind");
    for (char& c : n) c = static_cast<char>(std::toupper(c));
    if (!pb::JobKind_Parse("JOB_KIND_" + n, kind)) throw Usage{"--kind: plan, train or evaluate"};
    return true;
  }

  int Plan(const std::vector<std::string>& rest) {
    Args a(rest, {"detach"});
    pb::PlanRequest r;
    Track(a, r.mutable_track());
    r.set_ds_m(a.num("ds"));
    r.set_mu(a.num("mu"));
    r.set_boundary_margin_m(a.num("margin"));
    r.set_max_speed_mps(a.num("max-speed"));
    return Submit(a, r, [&](auto* c, auto& q, auto* o) { return jobs_->SubmitPlan(c, q, o); });
  }

  int Train(const std::vector<std::string>& rest) {
    Args a(rest, {"detach", "until-lap"});
    pb::TrainRequest r;
    r.set_until_lap(a.has("until-lap"));
    a.str("until-lap");
    r.set_preset(a.required("preset"));
    Track(a, r.mutable_track());
    r.set_episodes(static_cast<int>(a.integer("episodes")));
    r.set_seed(static_cast<uint64_t>(a.integer("seed")));
    r.set_reference_plan_id(a.integer("plan-id"));
    r.set_checkpoint_every(static_cast<int>(a.integer("checkpoint-every")));
    if (a.has("stages")) {
      int m = 0, p = 0;
      if (std::sscanf(a.str("stages").c_str(), "%d,%d", &m, &p) != 2) throw Usage{"--stages needs M,P"};
      r.set_stage2_episode(m);
      r.set_stage3_episode(p);
    }
    return Submit(a, r, [&](auto* c, auto& q, auto* o) { return jobs_->SubmitTrain(c, q, o); });
  }

  int Evaluate(const std::vector<std::string>& rest) {
    Args a(rest, {"detach", "classical", "centreline"});
    pb::EvaluateRequest r;
    Track(a, r.mutable_track());
    if (a.has("classical") == a.has("run")) throw Usage{"give exactly one of --run N or --classical"};
    if (a.has("classical")) {
      r.set_classical(true);
    } else {
      r.set_policy_run_id(a.integer("run"));
    }
    a.str("classical");
    r.set_laps(static_cast<int>(a.integer("laps")));
    r.set_seed(static_cast<uint64_t>(a.integer("seed")));
    r.set_reference_plan_id(a.integer("plan-id"));
    r.set_centreline(a.has("centreline"));
    a.str("centreline");
    return Submit(a, r, [&](auto* c, auto& q, auto* o) { return jobs_->SubmitEvaluate(c, q, o); });
  }

  int Jobs(const std::vector<std::string>& rest) {
    if (rest.empty()) throw Usage{"jobs needs list, show, watch or cancel"};
    const std::string sub = rest[0];
    Args a(std::vector<std::string>(rest.begin() + 1, rest.end()), {});
    if (sub == "list") {
      pb::ListJobsRequest r;
      pb::JobKind k;
      if (Kind(a, &k)) r.set_kind(k);
      if (a.has("state")) {
        pb::JobState s;
        std::string n = a.str("state");
        for (char& c : n) c = static_cast<char>(std::toupper(c));
        if (!pb::JobState_Parse("JOB_STATE_" + n, &s)) throw Usage{"--state: queued, running, succeeded, failed, cancelled, interrupted"};
        r.set_state(s);
      }
      r.set_experiment(a.str("experiment"));
      a.Done();
      do {
        pb::ListJobsResponse resp;
        if (int rc = Call([&](auto* c, auto& q, auto* o) { return jobs_->ListJobs(c, q, o); }, r, &resp)) return rc;
        for (const pb::Job& j : resp.jobs()) PrintJob(j);
        r.set_page_token(resp.next_page_token());
      } while (!r.page_token().empty());
      return 0;
    }
    if (a.positional().size() != 1) throw Usage{"jobs " + sub + " needs a job id"};
    const std::string id = a.positional()[0];
    if (sub == "show") {
      a.Done();
      pb::GetJobRequest r;
      r.set_job_id(id);
      pb::Job j;
      if (int rc = Call([&](auto* c, auto& q, auto* o) { return jobs_->GetJob(c, q, o); }, r, &j)) return rc;
      PrintJob(j);
      return 0;
    }
    if (sub == "watch") {
      const int64_t after = a.integer("after");
      a.Done();
      return Watch(id, after, /*print_events=*/true);
    }
    if (sub == "cancel") {
      a.Done();
      pb::CancelJobRequest r;
      r.set_job_id(id);
      pb::Job j;
      if (int rc = Call([&](auto* c, auto& q, auto* o) { return jobs_->CancelJob(c, q, o); }, r, &j)) return rc;
      PrintJob(j);
      return 0;
    }
    throw Usage{"jobs needs list, show, watch or cancel"};
  }

  void PrintLap(const pb::Lap& l) {
    if (json_) {
      std::cout << Json(l) << "\n";
      return;
    }
    std::cout << std::fixed << std::setprecision(2) << "lap " << l.id() << "  run " << l.run_id()
              << "  " << l.track() << "  " << l.method() << "  "
              << (l.completed() ? std::to_string(l.lap_time_s()).substr(0, std::to_string(l.lap_time_s()).find('.') + 4) + " s"
                                : l.end_reason())
              << "  sideslip max " << l.sideslip_max_deg() << " deg  speed max/avg " << l.speed_max_mps()
              << "/" << l.speed_avg_mps() << " m/s  L.O. max/avg " << l.offset_max_m() << "/"
              << l.offset_avg_m() << " m" << std::defaultfloat << "\n";
  }

  int Laps(const std::vector<std::string>& rest) {
    if (rest.empty()) throw Usage{"laps needs list, show or export"};
    const std::string sub = rest[0];
    Args a(std::vector<std::string>(rest.begin() + 1, rest.end()), {"completed"});
    if (sub == "list") {
      pb::ListLapsRequest r;
      r.set_track(a.str("track"));
      r.set_method(a.str("method"));
      r.set_run_id(a.integer("run"));
      r.set_max_lap_time_s(a.num("max-time"));
      r.set_completed_only(a.has("completed"));
      a.str("completed");
      a.Done();
      do {
        pb::ListLapsResponse resp;
        if (int rc = Call([&](auto* c, auto& q, auto* o) { return query_->ListLaps(c, q, o); }, r, &resp)) return rc;
        for (const pb::Lap& l : resp.laps()) PrintLap(l);
        r.set_page_token(resp.next_page_token());
      } while (!r.page_token().empty());
      return 0;
    }
    if (a.positional().size() != 1) throw Usage{"laps " + sub + " needs a lap id"};
    pb::GetLapRequest r;
    char* end = nullptr;
    r.set_lap_id(std::strtoll(a.positional()[0].c_str(), &end, 10));
    if (*end != '\0') throw Usage{"lap id must be a number"};
    const std::string out_path = a.str("out");
    a.Done();
    pb::Lap lap;
    if (int rc = Call([&](auto* c, auto& q, auto* o) { return query_->GetLap(c, q, o); }, r, &lap)) return rc;
    if (sub == "show") {
      pb::Lap summary = lap;
      summary.clear_trace();
      PrintLap(summary);
      if (!json_) std::cout << "trace: " << lap.trace().rows() << " steps, columns " << lap.trace().columns_size() << "\n";
      return 0;
    }
    if (sub != "export") throw Usage{"laps needs list, show or export"};
    std::ofstream file;
    if (!out_path.empty()) {
      file.open(out_path);
      if (!file) {
        std::cerr << "driftctl: cannot write " << out_path << "\n";
        return 1;
      }
    }
    std::ostream& out = out_path.empty() ? std::cout : file;
    const pb::Trace& t = lap.trace();
    for (int c = 0; c < t.columns_size(); ++c) out << (c ? "," : "") << t.columns(c);
    out << "\n" << std::setprecision(10);
    for (int i = 0; i < t.rows(); ++i) {
      for (int c = 0; c < t.columns_size(); ++c) out << (c ? "," : "") << t.values(c * t.rows() + i);
      out << "\n";
    }
    return 0;
  }

  int Runs(const std::vector<std::string>& rest) {
    if (rest.empty()) throw Usage{"runs needs list or compare"};
    const std::string sub = rest[0];
    Args a(std::vector<std::string>(rest.begin() + 1, rest.end()), {});
    auto print = [&](const pb::Run& run) {
      if (json_) {
        std::cout << Json(run) << "\n";
        return;
      }
      std::cout << "run " << run.id() << "  " << run.experiment() << "  " << KindName(run.kind())
                << "  " << run.status() << "  " << run.job_id();
      for (const auto& [k, v] : run.params()) std::cout << "  " << k << "=" << v;
      std::cout << "\n";
    };
    if (sub == "list") {
      pb::ListRunsRequest r;
      r.set_experiment(a.str("experiment"));
      pb::JobKind k;
      if (Kind(a, &k)) r.set_kind(k);
      a.Done();
      do {
        pb::ListRunsResponse resp;
        if (int rc = Call([&](auto* c, auto& q, auto* o) { return query_->ListRuns(c, q, o); }, r, &resp)) return rc;
        for (const pb::Run& run : resp.runs()) print(run);
        r.set_page_token(resp.next_page_token());
      } while (!r.page_token().empty());
      return 0;
    }
    if (sub != "compare") throw Usage{"runs needs list or compare"};
    a.Done();
    if (a.positional().size() < 2) throw Usage{"runs compare needs two or more run ids"};
    std::vector<pb::Run> runs;
    for (const std::string& id : a.positional()) {
      pb::GetRunRequest r;
      r.set_run_id(std::atoll(id.c_str()));
      pb::Run run;
      if (int rc = Call([&](auto* c, auto& q, auto* o) { return query_->GetRun(c, q, o); }, r, &run)) return rc;
      runs.push_back(run);
    }
    if (json_) {
      for (const pb::Run& r : runs) print(r);
      return 0;
    }
    // One row per param and latest metric, one column per run.
    std::map<std::string, std::vector<std::string>> rows;
    for (size_t i = 0; i < runs.size(); ++i) {
      for (const auto& [k, v] : runs[i].params()) rows["param " + k].resize(runs.size()), rows["param " + k][i] = v;
      for (const auto& [k, v] : runs[i].latest_metrics()) {
        std::ostringstream os;
        os << std::setprecision(6) << v;
        rows["metric " + k].resize(runs.size());
        rows["metric " + k][i] = os.str();
      }
    }
    std::cout << std::left << std::setw(32) << "";
    for (const pb::Run& r : runs) std::cout << std::setw(16) << ("run " + std::to_string(r.id()));
    std::cout << "\n" << std::setw(32) << "status";
    for (const pb::Run& r : runs) std::cout << std::setw(16) << r.status();
    std::cout << "\n";
    for (auto& [k, vals] : rows) {
      vals.resize(runs.size());
      std::cout << std::setw(32) << k;
      for (const std::string& v : vals) std::cout << std::setw(16) << (v.empty() ? "-" : v);
      std::cout << "\n";
    }
    return 0;
  }

  int Tracks(const std::vector<std::string>& rest) {
    Args a(rest, {});
    a.Done();
    pb::ListTracksResponse resp;
    if (int rc = Call([&](auto* c, auto& q, auto* o) { return query_->ListTracks(c, q, o); }, pb::ListTracksRequest(), &resp)) return rc;
    if (json_) {
      std::cout << Json(resp) << "\n";
      return 0;
    }
    for (const pb::TrackInfo& t : resp.tracks()) {
      std::cout << std::left << std::setw(28) << t.name() << std::right << std::fixed
                << std::setprecision(1) << std::setw(9) << t.length_m() << " m  "
                << (t.closed() ? "closed" : "open") << std::defaultfloat << "\n";
    }
    return 0;
  }

  int Info(const std::vector<std::string>& rest) {
    Args a(rest, {});
    a.Done();
    pb::ServerInfo info;
    if (int rc = Call([&](auto* c, auto& q, auto* o) { return query_->GetServerInfo(c, q, o); }, pb::GetServerInfoRequest(), &info)) return rc;
    if (json_) {
      std::cout << Json(info) << "\n";
    } else {
      std::cout << "driftlabd " << info.version() << " (" << info.build() << ")\n"
                << "database " << info.database() << "\nworkers " << info.workers()
                << ", queue limit " << info.queue_limit() << "\nsessions " << info.open_sessions()
                << "/" << info.max_sessions() << "\n";
    }
    return 0;
  }

  int Sim(const std::vector<std::string>& rest) {
    Args a(rest, {"classical-env", "auto-reset", "random-start"});
    pb::CreateSessionRequest c;
    Track(a, c.mutable_track());
    c.set_num_envs(static_cast<int>(a.integer("envs", 1)));
    c.set_seed(static_cast<uint64_t>(a.integer("seed")));
    c.set_reference_plan_id(a.integer("plan-id"));
    c.set_preset(a.str("preset"));
    c.set_max_steps(static_cast<int>(a.integer("max-steps")));
    c.set_classical_env(a.has("classical-env"));
    c.set_auto_reset(a.has("auto-reset"));
    c.set_random_start(a.has("random-start"));
    a.str("random-start");
    a.str("classical-env");
    a.str("auto-reset");
    a.Done();
    pb::CreateSessionResponse sess;
    if (int rc = Call([&](auto* x, auto& q, auto* o) { return sim_->CreateSession(x, q, o); }, c, &sess)) return rc;
    std::cout << Json(sess) << std::endl;
    auto reset = [&]() {
      pb::ResetRequest r;
      r.set_session_id(sess.session_id());
      pb::ResetResponse resp;
      int rc = Call([&](auto* x, auto& q, auto* o) { return sim_->Reset(x, q, o); }, r, &resp);
      if (!rc) std::cout << Json(resp) << std::endl;
      return rc;
    };
    int rc = reset();
    std::string line;
    while (rc == 0 && std::getline(std::cin, line)) {
      if (line.empty() || line[0] == '#') continue;
      if (line == "reset") {
        rc = reset();
        continue;
      }
      pb::StepRequest s;
      s.set_session_id(sess.session_id());
      std::istringstream in(line);
      std::string tok;
      while (in >> tok) {
        char* end = nullptr;
        const double v = std::strtod(tok.c_str(), &end);
        if (*end != '\0') {
          std::cerr << "driftctl: '" << tok << "' is not a number (a step line holds envs x 2 numbers, or 'reset')\n";
          rc = 2;
          break;
        }
        s.add_actions(v);
      }
      if (rc) break;
      pb::StepResponse resp;
      rc = Call([&](auto* x, auto& q, auto* o) { return sim_->Step(x, q, o); }, s, &resp);
      if (!rc) std::cout << Json(resp) << std::endl;
    }
    pb::CloseSessionRequest cl;
    cl.set_session_id(sess.session_id());
    pb::CloseSessionResponse cr;
    Call([&](auto* x, auto& q, auto* o) { return sim_->CloseSession(x, q, o); }, cl, &cr);
    return rc;
  }

  bool json_;
  std::string target_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<pb::Jobs::Stub> jobs_;
  std::unique_ptr<pb::Sim::Stub> sim_;
  std::unique_ptr<pb::Query::Stub> query_;
};

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  std::string server = std::getenv("DRIFTLAB_SERVER") ? std::getenv("DRIFTLAB_SERVER") : "127.0.0.1:50051";
  bool json = false;
  size_t i = 0;
  for (; i < args.size(); ++i) {
    if (args[i] == "--server" && i + 1 < args.size()) {
      server = args[++i];
    } else if (args[i] == "--json") {
      json = true;
    } else if (args[i] == "--help" || args[i] == "-h" || args[i] == "help") {
      std::cout << kUsage;
      return 0;
    } else {
      break;
    }
  }
  if (i >= args.size()) {
    std::cerr << kUsage;
    return 2;
  }
  const std::string cmd = args[i];
  std::vector<std::string> rest(args.begin() + i + 1, args.end());
  // --json may also follow the command.
  for (auto it = rest.begin(); it != rest.end();) {
    if (*it == "--json") {
      json = true;
      it = rest.erase(it);
    } else {
      ++it;
    }
  }
  try {
    return Cli(server, json).Run(cmd, rest);
  } catch (const Usage& u) {
    std::cerr << "driftctl " << cmd << ": " << u.message << "\n" << kUsage;
    return 2;
  }
}
