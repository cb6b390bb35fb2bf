// driftctl: the command-line client of a driftlab server. Knows only the proto
// (proto/driftlab/v1/driftlab.proto).
//
// Users name resources bare ("senato", "3", "foo") or in full ("tracks/senato", "jobs/3",
// "experiments/foo"); driftctl adds the collection. A flag sets its request field only when it
// is given, so `--margin 0` asks for a zero margin and an absent flag leaves the server's
// default. Text output shows times in local ISO-8601 and enums as lower-case words; --json prints
// the API messages in the proto3 JSON mapping.
//
// The connection (address, TLS, the bearer token sent as metadata on every call) comes from
// flags and environment variables: connection.h.
//
// Exit codes: 0 success; 1 the server refused the request (the status, and for INVALID_ARGUMENT
// each bad field, on stderr; a refused token or scope with what to do); 2 usage, or an unreadable
// connection file; 3 the job ended failed, cancelled or interrupted; 4 the server is unreachable
// or the TLS handshake failed.
#include <google/protobuf/util/json_util.h>
#include <grpc/support/log.h>
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <chrono>
#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <limits>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "client/cli/connection.h"
#include "driftlab/v1/driftlab.grpc.pb.h"
#include "google/rpc/error_details.pb.h"
#include "google/rpc/status.pb.h"

namespace {

namespace pb = ::driftlab::v1;
namespace gp = ::google::protobuf;

constexpr const char* kUsage =
    R"(usage: driftctl [--server HOST:PORT] [--json] [connection] <command> [args]
  plan --track T [--csv FILE] [--surface S] [--ds M] [--mu MU] [--margin M] [--max-speed V]
       [--max-iterations N] [--threads N] [resources] [--experiment E] [--request-id ID]
       [--detach]
  train --preset P --track T [--csv FILE] [--surface S] [--episodes N] [--stages M,P]
        [--seed S] [--checkpoint-every N] [--plan-id PLAN] [--allow-surface-mismatch]
        [--until-lap] [--overlap] [--max-env-steps N] [--max-train-time T] [resources]
        [--experiment E] [--request-id ID] [--detach]
                                       --max-env-steps, --max-train-time: a training budget
                                       (env steps; wall time as for --time-limit); with one,
                                       --episodes defaults to no limit
  train --resume RUN [--episodes N] [--max-env-steps N] [--max-train-time T]
        [--checkpoint-every N] [--until-lap] [resources] [--experiment E] [--request-id ID]
        [--detach]
                                       continues an ended train run (3 or runs/3) from its
                                       latest checkpoint, in that run, with its own preset,
                                       track, plan, seed, surface and stages; --episodes and
                                       the budget are the new totals (default: the run's)
  evaluate (--run RUN | --classical | --nmpc) --track T [--csv FILE] [--surface S] [--laps K]
           [--seed S] [--plan-id PLAN | --centreline] [--allow-surface-mismatch]
           [--randomisation F] [--checkpoint best|latest] [resources] [--experiment E]
           [--request-id ID] [--detach]
                                       --randomisation: each lap's friction and mass within
                                       +-F (e.g. 0.1), drawn from the lap's seed; default 0,
                                       the nominal plant, where a lap repeats exactly
                                       --checkpoint: the run's best evaluated policy
                                       (default, when it has one) or its latest
  resources: [--cpus N] [--memory-mib N] [--time-limit T]
                                       what a cluster executor (Slurm; `info` names the
                                       server's) asks for the job: CPUs, memory in MiB, and
                                       wall time in seconds or as 90m, 2h, 1h30m, 1d; each
                                       unset one is derived from the job; the local executor
                                       ignores them
  jobs list [--kind K] [--state S] [--experiment E] | jobs show JOB | jobs watch JOB [--after N]
  jobs cancel JOB                      (show, list and watch say where a job runs: local on
                                       HOST, or its Slurm batch job, state, why it is pending,
                                       node, attempt and last heartbeat)
  laps list [--track T] [--surface S] [--method M] [--run RUN] [--max-time S] [--completed]
  laps show LAP
  laps export LAP [--out FILE]         the lap's per-step trace as CSV
  plans list [--track T] [--surface S] | plans show PLAN
  plans export PLAN [--out FILE]       the plan as driftlabd's plan CSV (driftlabd train --plan)
  runs list [--experiment E] [--kind K] | runs show RUN | runs compare RUN RUN...
  runs metrics RUN KEY [--max-points N] [--csv]
                                       a stored metric's history (step, wall time, value)
  tracks                               built-in tracks
  surfaces | surfaces show S           tyre-road surfaces (tarmac, the default, first)
  sim --track T [--csv FILE] [--surface S] [--envs N] [--seed S] [--plan-id PLAN]
      [--allow-surface-mismatch] [--preset P] [--max-steps N] [--classical-env]
      [--auto-reset] [--random-start] [--action-latency] [--randomise] [--unary]
                                       a session stepped from stdin: one line per step with
                                       envs x 2 numbers (steer throttle ...), or "reset"; prints
                                       the session, then one JSON line per reset or step (over
                                       one stream; --unary: one call each)
  info                                 server version, build, limits, executor (local, slurm)
  study run [SPEC.json] [--methods M,M...] [--tracks T[:SEEDS],...] [--surfaces S,S...]
            [--env-steps N | --train-time T] [--eval-laps K] [--eval-randomisation F]
            [--parallel N] [--checkpoint-every N] [--overlap] [--name TEXT] [--experiment E]
            [--request-id ID] [--detach]
                                       a study (docs/results.md): every method on every track,
                                       surface and seed (training methods: seeds 1..SEEDS, each
                                       with the same budget), then K evaluation laps per cell,
                                       run as ordinary jobs by the server; SPEC.json is a
                                       StudySpec in proto JSON, the flags override it; waits and
                                       prints each cell as it changes unless --detach; a
                                       repeated --request-id returns the same study; the
                                       evaluation laps' plant varies by +-F (default 0.1)
  study list | study show STUDY | study watch STUDY
  study cancel STUDY | study resume STUDY
                                       resume continues a cancelled study: unfinished cells
                                       from their checkpoints, finished ones never again (a
                                       study interrupted by a server restart continues itself)
  study reevaluate STUDY [--methods M,M...] [--eval-randomisation F] [--eval-laps K]
                                       evaluates an ended study's cells again (all but plan,
                                       or those of the methods), training kept; new settings
                                       are stored in its spec and apply to every cell
  study report STUDY [--out DIR]       from the store, now: the results table (table.md,
                                       table.csv, cells.csv) and the figures (PNG and SVG) in
                                       DIR (default study-N), with /usr/bin/python3 -m
                                       driftlab.report (python3-matplotlib)
Names are bare (senato, gravel, 3, foo) or full (tracks/senato, surfaces/gravel, jobs/3,
runs/5, plans/7, laps/9, experiments/foo). --surface defaults to tarmac (evaluate: the policy
run's); a reference plan made on another surface is refused unless --allow-surface-mismatch.
Presets: mlt-tgrl, mlt-rl, cl-tgrl, cl-rl, cai2020, mlt-tgrl-no-end-reward, mlt-tgrl-no-aas,
mlt-tgrl-tuned (tuned beside the paper; docs/trainer.md).
The server comes from --server, else
$DRIFTLAB_SERVER, else 127.0.0.1:50051. plan, train and evaluate wait for the job with a
progress bar unless --detach (then they print the job's name).
Connection (before or after the command; each flag overrides its environment variable):
  --ca FILE              $DRIFTLAB_CA: PEM of the CA to trust; turns TLS on
  --tls                  $DRIFTLAB_TLS=1: TLS with the system's CA roots
  --client-cert FILE --client-key FILE
                         $DRIFTLAB_CLIENT_CERT, $DRIFTLAB_CLIENT_KEY: mutual TLS
  --tls-server-name NAME $DRIFTLAB_TLS_SERVER_NAME: the name the server's certificate must
                         hold (default: the host of --server)
  --token-file FILE      $DRIFTLAB_TOKEN_FILE: the bearer token is the file's first line;
                         or the token itself in $DRIFTLAB_TOKEN. There is no --token flag:
                         a command line shows in ps.
Exit codes: 0 ok, 1 refused by the server (also a missing or refused token), 2 usage (also
an unreadable --ca, --client-cert, --client-key or --token-file), 3 job failed/cancelled/
interrupted (study: a cell did not succeed), 4 server unreachable (also a failed TLS
handshake).
)";

struct Usage {
  std::string message;
};

// A resource name from what a user typed: Name("jobs", "3") and Name("jobs", "jobs/3") are both
// "jobs/3".
std::string Name(const std::string& collection, const std::string& typed) {
  const std::string prefix = collection + "/";
  return typed.rfind(prefix, 0) == 0 ? typed : prefix + typed;
}

// An enum value as a lower-case word: JOB_STATE_SUCCEEDED -> "succeeded", PRESET_MLT_TGRL ->
// "mlt-tgrl", END_REASON_U_TURN -> "u-turn". A value this client does not know prints as its
// number.
std::string Word(const gp::EnumDescriptor* d, const std::string& prefix, int value) {
  const gp::EnumValueDescriptor* v = d->FindValueByNumber(value);
  if (v == nullptr) return std::to_string(value);
  std::string w = v->name().rfind(prefix, 0) == 0 ? v->name().substr(prefix.size()) : v->name();
  for (char& c : w) c = c == '_' ? '-' : static_cast<char>(std::tolower(c));
  return w;
}
std::string StateWord(pb::JobState s) { return Word(pb::JobState_descriptor(), "JOB_STATE_", s); }
std::string KindWord(pb::JobKind k) { return Word(pb::JobKind_descriptor(), "JOB_KIND_", k); }
std::string PresetWord(pb::Preset p) { return Word(pb::Preset_descriptor(), "PRESET_", p); }
std::string EndWord(pb::EndReason r) { return Word(pb::EndReason_descriptor(), "END_REASON_", r); }

// The inverse of Word for a flag's value; UNSPECIFIED is refused. Throws Usage listing the words.
int ParseWord(const gp::EnumDescriptor* d, const std::string& prefix, const std::string& flag,
              const std::string& typed) {
  std::string n = prefix;
  for (char c : typed) n += c == '-' ? '_' : static_cast<char>(std::toupper(c));
  const gp::EnumValueDescriptor* v = d->FindValueByName(n);
  if (v != nullptr && v->number() != 0) return v->number();
  std::string words;
  for (int i = 0; i < d->value_count(); ++i) {
    if (d->value(i)->number() == 0) continue;
    words += (words.empty() ? "" : ", ") + Word(d, prefix, d->value(i)->number());
  }
  throw Usage{"--" + flag + ": '" + typed + "' is not one of " + words};
}

// A Timestamp as local ISO-8601 with the UTC offset ("2026-12-16T07:10:29+01:00"); "-" if unset.
std::string LocalTime(const gp::Timestamp& t) {
  if (t.seconds() == 0 && t.nanos() == 0) return "-";
  const time_t s = static_cast<time_t>(t.seconds());
  struct tm tm;
  if (localtime_r(&s, &tm) == nullptr) return std::to_string(t.seconds());
  char date[32];
  std::strftime(date, sizeof date, "%Y-%m-%dT%H:%M:%S", &tm);
  const long offset_min = std::labs(tm.tm_gmtoff) / 60;
  char out[64];
  std::snprintf(out, sizeof out, "%s%c%02ld:%02ld", date, tm.tm_gmtoff < 0 ? '-' : '+',
                offset_min / 60, offset_min % 60);
  return out;
}

// An output field that may be empty, as "-" then.
std::string Or(const std::string& v) { return v.empty() ? "-" : v; }

std::string Num(double v, int precision = 6) {
  std::ostringstream os;
  os << std::setprecision(precision) << v;
  return os.str();
}
std::string Fixed(double v, int decimals) {
  std::ostringstream os;
  os << std::fixed << std::setprecision(decimals) << v;
  return os.str();
}

std::string Json(const gp::Message& m) {
  std::string out;
  gp::util::JsonPrintOptions o;
  o.preserve_proto_field_names = true;
  o.always_print_primitive_fields = true;
  (void)gp::util::MessageToJsonString(m, &out, o);
  return out;
}

std::string TrackText(const pb::TrackSource& t) {
  if (t.source_case() == pb::TrackSource::kCsv) {
    return "csv:" + (t.csv_name().empty() ? std::string("upload") : t.csv_name());
  }
  return t.track();
}

// The fields a spec sets, as "key=value" words in field order (a set optional zero included).
std::string FieldsText(const gp::Message& m) {
  std::vector<const gp::FieldDescriptor*> fields;
  m.GetReflection()->ListFields(m, &fields);
  const gp::Reflection* r = m.GetReflection();
  std::string out;
  for (const gp::FieldDescriptor* f : fields) {
    if (f->is_repeated()) continue;
    std::string v;
    switch (f->cpp_type()) {
      case gp::FieldDescriptor::CPPTYPE_MESSAGE: {
        const gp::Message& sub = r->GetMessage(m, f);
        v = f->message_type() == pb::TrackSource::descriptor()
                ? TrackText(static_cast<const pb::TrackSource&>(sub))
                : "{" + FieldsText(sub) + "}";
        break;
      }
      case gp::FieldDescriptor::CPPTYPE_ENUM:
        v = f->enum_type() == pb::Preset_descriptor()
                ? PresetWord(pb::Preset(r->GetEnumValue(m, f)))
                : r->GetEnum(m, f)->name();
        break;
      case gp::FieldDescriptor::CPPTYPE_DOUBLE:
        v = Num(r->GetDouble(m, f));
        break;
      case gp::FieldDescriptor::CPPTYPE_INT32:
        v = std::to_string(r->GetInt32(m, f));
        break;
      case gp::FieldDescriptor::CPPTYPE_INT64:
        v = std::to_string(r->GetInt64(m, f));
        break;
      case gp::FieldDescriptor::CPPTYPE_UINT64:
        v = std::to_string(r->GetUInt64(m, f));
        break;
      case gp::FieldDescriptor::CPPTYPE_BOOL:
        v = r->GetBool(m, f) ? "true" : "false";
        break;
      case gp::FieldDescriptor::CPPTYPE_STRING:
        v = r->GetString(m, f);
        break;
      default:
        continue;
    }
    out += (out.empty() ? "" : " ") + f->name() + "=" + v;
  }
  return out;
}

// "plan track=tracks/senato ds_m=2 boundary_margin_m=0".
std::string SpecText(const pb::JobSpec& spec) {
  switch (spec.spec_case()) {
    case pb::JobSpec::kPlan:
      return "plan " + FieldsText(spec.plan());
    case pb::JobSpec::kTrain:
      return "train " + FieldsText(spec.train());
    case pb::JobSpec::kEvaluate:
      return "evaluate " + FieldsText(spec.evaluate());
    default:
      return "-";
  }
}

std::string CodeWords(int code) {
  static const char* kWords[] = {"ok",
                                 "cancelled",
                                 "unknown",
                                 "invalid argument",
                                 "deadline exceeded",
                                 "not found",
                                 "already exists",
                                 "permission denied",
                                 "resource exhausted",
                                 "failed precondition",
                                 "aborted",
                                 "out of range",
                                 "unimplemented",
                                 "internal",
                                 "unavailable",
                                 "data loss",
                                 "unauthenticated"};
  return code >= 0 && code <= 16 ? kWords[code] : "error " + std::to_string(code);
}

// Arguments after the command: flags with values ("--k v" or "--k=v"), switches and
// positionals. Each accessor marks its flag used; Done() refuses the rest.
// Levenshtein distance, for "did you mean" hints on short option names.
size_t EditDistance(const std::string& a, const std::string& b) {
  std::vector<size_t> row(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    size_t diagonal = row[0];
    row[0] = i;
    for (size_t j = 1; j <= b.size(); ++j) {
      const size_t up = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diagonal + (a[i - 1] == b[j - 1] ? 0 : 1)});
      diagonal = up;
    }
  }
  return row[b.size()];
}

class Args {
 public:
  Args(const std::vector<std::string>& a, const std::set<std::string>& switches) {
    for (size_t i = 0; i < a.size(); ++i) {
      if (a[i].rfind("--", 0) != 0 || a[i].size() == 2) {
        pos_.push_back(a[i]);
        continue;
      }
      std::string name = a[i].substr(2);
      const size_t eq = name.find('=');
      if (eq != std::string::npos) {
        if (switches.count(name.substr(0, eq)))
          throw Usage{"--" + name.substr(0, eq) + " takes no value"};
        flags_[name.substr(0, eq)] = name.substr(eq + 1);
      } else if (switches.count(name)) {
        flags_[name] = "1";
      } else if (i + 1 < a.size()) {
        flags_[name] = a[++i];
      } else {
        throw Usage{"--" + name + " needs a value"};
      }
    }
  }
  bool has(const std::string& k) const { return flags_.count(k) > 0; }
  // A switch: whether it was given.
  bool on(const std::string& k) {
    used_.insert(k);
    return has(k);
  }
  std::string str(const std::string& k, const std::string& def = "") {
    used_.insert(k);
    auto it = flags_.find(k);
    return it == flags_.end() ? def : it->second;
  }
  std::string required(const std::string& k) {
    if (!has(k)) {
      // A misspelt flag ("--trak") is the likelier mistake than a forgotten one: say so.
      for (const auto& [given, v] : flags_) {
        if (!used_.count(given) && EditDistance(given, k) <= 2) {
          throw Usage{"unknown option --" + given + " (did you mean --" + k + "?)"};
        }
      }
      throw Usage{"--" + k + " is required"};
    }
    return str(k);
  }
  // The flag's value as a number, when given.
  std::optional<double> real(const std::string& k) {
    if (!has(k)) return std::nullopt;
    const std::string v = str(k);
    char* end = nullptr;
    errno = 0;
    const double d = std::strtod(v.c_str(), &end);
    if (v.empty() || *end != '\0' || errno == ERANGE || std::isnan(d)) {
      throw Usage{"--" + k + " needs a number, not '" + v + "'"};
    }
    return d;
  }
  std::optional<int32_t> int32(const std::string& k) {
    const std::optional<long long> v =
        integer(k, std::numeric_limits<int32_t>::min(), std::numeric_limits<int32_t>::max());
    if (!v) return std::nullopt;
    return static_cast<int32_t>(*v);
  }
  std::optional<int64_t> int64(const std::string& k) {
    return integer(k, std::numeric_limits<long long>::min(), std::numeric_limits<long long>::max());
  }
  std::optional<uint64_t> uint64(const std::string& k) {
    if (!has(k)) return std::nullopt;
    const std::string v = str(k);
    char* end = nullptr;
    errno = 0;
    const unsigned long long u = std::strtoull(v.c_str(), &end, 10);
    if (v.empty() || !std::isdigit(static_cast<unsigned char>(v[0])) || *end != '\0' ||
        errno == ERANGE) {
      throw Usage{"--" + k + " needs a whole number >= 0, not '" + v + "'"};
    }
    return static_cast<uint64_t>(u);
  }
  const std::vector<std::string>& positional() const { return pos_; }
  void Done() const {
    for (const auto& [k, v] : flags_) {
      if (!used_.count(k)) throw Usage{"unknown option --" + k};
    }
  }

 private:
  std::optional<long long> integer(const std::string& k, long long lo, long long hi) {
    if (!has(k)) return std::nullopt;
    const std::string v = str(k);
    char* end = nullptr;
    errno = 0;
    const long long n = std::strtoll(v.c_str(), &end, 10);
    if (v.empty() || *end != '\0' || errno == ERANGE) {
      throw Usage{"--" + k + " needs a whole number, not '" + v + "'"};
    }
    if (n < lo || n > hi) throw Usage{"--" + k + " is out of range: " + v};
    return n;
  }

  std::map<std::string, std::string> flags_;
  std::vector<std::string> pos_;
  std::set<std::string> used_;
};

// A job's progress in whole percent, within [0, 100].
int Percent(const pb::Job& j) {
  const double p = std::isfinite(j.progress()) ? j.progress() : 0;
  return static_cast<int>(100 * std::clamp(p, 0.0, 1.0) + 0.5);
}

// A job's result in words: "plans/3  laps/4  lap 30.910 s  converged".
std::string ResultText(const pb::Job& j) {
  std::ostringstream os;
  switch (j.result_case()) {
    case pb::Job::kPlanResult: {
      const pb::PlanJobResult& r = j.plan_result();
      if (!r.plan().empty()) os << r.plan() << "  ";
      if (!r.lap().empty()) os << r.lap() << "  ";
      os << "lap " << Fixed(r.lap_time_s(), 3) << " s  "
         << (r.converged() ? "converged" : "not converged");
      break;
    }
    case pb::Job::kTrainResult: {
      const pb::TrainJobResult& r = j.train_result();
      os << "episodes " << r.episodes_done() << "  env steps " << r.env_steps();
      if (r.has_checkpoint()) os << "  checkpoint at episode " << r.checkpoint_episode();
      if (r.has_first_lap_time_s()) {
        os << "  first lap " << Fixed(r.first_lap_time_s(), 3) << " s at episode "
           << r.first_lap_episode();
      }
      if (r.best_eval_lap_time_s() > 0) {
        os << "  best eval lap " << Fixed(r.best_eval_lap_time_s(), 3) << " s";
      }
      break;
    }
    case pb::Job::kEvaluateResult: {
      const pb::EvaluateJobResult& r = j.evaluate_result();
      const pb::LapStatistics& s = r.statistics();
      os << "laps " << r.laps_size() << "  completed " << s.completed_laps() << "/" << s.laps();
      if (s.completed_laps() > 0) {
        os << "  lap min/avg " << Fixed(s.lap_time_min_s(), 3) << "/"
           << Fixed(s.lap_time_avg_s(), 3) << " s";
      }
      break;
    }
    case pb::Job::kError:
      os << "error: " << CodeWords(j.error().code()) << ": " << j.error().message();
      break;
    default:
      break;
  }
  return os.str();
}

// How long before `now` a Timestamp was, in words: "3 s ago", "4 min ago", "2 h ago"; a time
// ahead of this machine's clock (skew) reads "0 s ago".
std::string Ago(const gp::Timestamp& t, time_t now) {
  const long long s = std::max<long long>(0, static_cast<long long>(now) - t.seconds());
  if (s < 120) return std::to_string(s) + " s ago";
  if (s < 120 * 60) return std::to_string(s / 60) + " min ago";
  return std::to_string(s / 3600) + " h ago";
}

// Slurm's state with its reason when it gives one: "RUNNING", "PENDING: Resources". squeue says
// "None" when it has no reason.
std::string SlurmStateText(const pb::Execution& e) {
  std::string s = Or(e.slurm_state());
  if (!e.slurm_reason().empty() && e.slurm_reason() != "None") s += ": " + e.slurm_reason();
  return s;
}

// Where a job runs, in full (jobs show): "local on HOST", "slurm, batch job 1234 (RUNNING) on
// node1, attempt 1, last heartbeat 3 s ago", "slurm, batch job 1234 (PENDING: Priority),
// attempt 1", "slurm, not submitted yet". "" when the server says nothing (an older one).
std::string ExecutionText(const pb::Execution& e, time_t now) {
  if (e.executor().empty()) return "";
  std::string s = e.executor();
  if (e.executor() == "local") return e.node().empty() ? s : s + " on " + e.node();
  if (e.slurm_job_id().empty()) {
    s += ", not submitted yet";
  } else {
    s += ", batch job " + e.slurm_job_id() + " (" + SlurmStateText(e) + ")";
  }
  if (!e.node().empty()) s += " on " + e.node();
  if (e.attempt() > 0) s += ", attempt " + std::to_string(e.attempt());
  if (e.has_last_heartbeat_time()) s += ", last heartbeat " + Ago(e.last_heartbeat_time(), now);
  return s;
}

// Where a job runs, in a column (jobs list): "local", "slurm:1234 RUNNING node1",
// "slurm:1234 PENDING (Resources)", "slurm" before sbatch; "-" when the server says nothing.
std::string ExecutionColumn(const pb::Execution& e) {
  if (e.executor().empty()) return "-";
  if (e.executor() == "local" || e.slurm_job_id().empty()) return e.executor();
  std::string s = e.executor() + ":" + e.slurm_job_id() + " " + Or(e.slurm_state());
  if (!e.slurm_reason().empty() && e.slurm_reason() != "None") s += " (" + e.slurm_reason() + ")";
  if (!e.node().empty()) s += " " + e.node();
  return s;
}

// A --time-limit value in seconds: a whole number of seconds ("5400", also negative or zero,
// which the server refuses with its range), or a duration of whole numbers with units d, h, m, s
// ("90m", "2h", "1h30m", "1d"). Throws Usage naming the flag.
int64_t DurationSeconds(const std::string& flag, const std::string& v) {
  const Usage bad{"--" + flag + " needs seconds or a duration such as 90m, 2h, 1h30m or 1d, not '" +
                  v + "'"};
  char* end = nullptr;
  errno = 0;
  const long long plain = std::strtoll(v.c_str(), &end, 10);
  if (!v.empty() && *end == '\0') {
    if (errno == ERANGE) throw Usage{"--" + flag + " is out of range: " + v};
    return plain;
  }
  long long total = 0;
  size_t i = 0;
  std::string units = "dhms";  // Each at most once, largest first.
  while (i < v.size()) {
    size_t j = i;
    while (j < v.size() && std::isdigit(static_cast<unsigned char>(v[j]))) ++j;
    if (j == i || j == v.size()) throw bad;
    const size_t unit = units.find(v[j]);
    if (unit == std::string::npos) throw bad;
    units = units.substr(unit + 1);
    const long long per = v[j] == 'd' ? 86400 : v[j] == 'h' ? 3600 : v[j] == 'm' ? 60 : 1;
    const long long n = j - i > 12 ? -1 : std::stoll(v.substr(i, j - i));
    if (n < 0 || n > (std::numeric_limits<int64_t>::max() - total) / per) {
      throw Usage{"--" + flag + " is out of range: " + v};
    }
    total += n * per;
    i = j + 1;
  }
  if (v.empty()) throw bad;
  return total;
}

class Cli {
 public:
  Cli(const driftctl::Connection& connection, const driftctl::ConnectionFlags& flags, bool json)
      : json_(json), target_(connection.target), connection_(connection), flags_(flags) {
    grpc::ChannelArguments args;
    args.SetMaxReceiveMessageSize(64 << 20);
    args.SetMaxSendMessageSize(64 << 20);
    driftctl::AddChannelArguments(connection_, &args);
    channel_ = grpc::CreateCustomChannel(target_, driftctl::ChannelCredentials(connection_), args);
    jobs_ = pb::JobService::NewStub(channel_);
    runs_ = pb::RunService::NewStub(channel_);
    laps_ = pb::LapService::NewStub(channel_);
    sessions_ = pb::SessionService::NewStub(channel_);
    tracks_ = pb::TrackService::NewStub(channel_);
    plans_ = pb::PlanService::NewStub(channel_);
    surfaces_ = pb::SurfaceService::NewStub(channel_);
    info_ = pb::InfoService::NewStub(channel_);
    studies_ = pb::StudyService::NewStub(channel_);
  }

  int Run(const std::string& cmd, const std::vector<std::string>& rest) {
    if (cmd == "plan") return Plan(rest);
    if (cmd == "train") return Train(rest);
    if (cmd == "evaluate") return Evaluate(rest);
    if (cmd == "jobs") return Jobs(rest);
    if (cmd == "laps") return Laps(rest);
    if (cmd == "runs") return Runs(rest);
    if (cmd == "plans") return Plans(rest);
    if (cmd == "tracks") return Tracks(rest);
    if (cmd == "surfaces") return Surfaces(rest);
    if (cmd == "sim") return Sim(rest);
    if (cmd == "info") return Info(rest);
    if (cmd == "study") return Study(rest);
    throw Usage{"unknown command '" + cmd + "'"};
  }

 private:
  // Calls a unary RPC with a deadline; on failure prints the status and returns its exit code.
  template <typename Req, typename Resp, typename Fn>
  int Call(Fn fn, const Req& req, Resp* resp, double timeout_s = 60) {
    grpc::ClientContext ctx;
    driftctl::Authorize(connection_, &ctx);
    ctx.set_deadline(std::chrono::system_clock::now() +
                     std::chrono::milliseconds(static_cast<int64_t>(timeout_s * 1000)));
    return Failed(fn(&ctx, req, resp));
  }

  // Prints a failed call's status (with the BadRequest field violations of its details) and
  // returns the exit code: 4 unreachable, else 1. 0 for OK.
  int Failed(const grpc::Status& st) {
    if (st.ok()) return 0;
    google::rpc::Status details;
    if (st.error_details().empty() || !details.ParseFromString(st.error_details())) {
      details.Clear();
    }
    return PrintStatus(st.error_code(), st.error_message(), details);
  }
  int PrintStatus(int code, const std::string& message, const google::rpc::Status& details) {
    const bool unreachable =
        code == grpc::StatusCode::UNAVAILABLE || code == grpc::StatusCode::DEADLINE_EXCEEDED;
    std::cerr << "driftctl: " << CodeWords(code) << ": " << message;
    if (unreachable) std::cerr << " (server " << target_ << ")";
    std::cerr << "\n";
    const std::string hint = Hint(code, message);
    if (!hint.empty()) std::cerr << "driftctl: " << hint << "\n";
    for (const gp::Any& any : details.details()) {
      google::rpc::BadRequest bad;
      if (!any.UnpackTo(&bad)) continue;
      for (const google::rpc::BadRequest::FieldViolation& v : bad.field_violations()) {
        std::cerr << "  " << v.field() << ": " << v.description() << "\n";
      }
    }
    return unreachable ? 4 : 1;
  }
  // What to do about a refused token or a failed TLS handshake; "" for other failures.
  std::string Hint(int code, const std::string& message) const {
    const driftctl::Connection& c = connection_;
    if (code == grpc::StatusCode::UNAUTHENTICATED) {
      if (c.token.empty()) {
        return "no token was sent: set DRIFTLAB_TOKEN, or give --token-file FILE (or "
               "DRIFTLAB_TOKEN_FILE)";
      }
      return "the token from " + c.token_source +
             " was refused: set DRIFTLAB_TOKEN or --token-file FILE to a valid one";
    }
    if (code == grpc::StatusCode::PERMISSION_DENIED) {
      return "the token" + (c.token.empty() ? std::string() : " from " + c.token_source) +
             " lacks the scope for this call (read < run < admin): set DRIFTLAB_TOKEN or "
             "--token-file FILE to one with a wider scope";
    }
    if (code != grpc::StatusCode::UNAVAILABLE) return "";
    std::string lower = message;
    std::transform(lower.begin(), lower.end(), lower.begin(),
                   [](unsigned char ch) { return static_cast<char>(std::tolower(ch)); });
    const bool tls_failure =
        lower.find("ssl") != std::string::npos || lower.find("handshake") != std::string::npos ||
        lower.find("certificate") != std::string::npos || lower.find("tls") != std::string::npos;
    // A TLS server that wants a client certificate closes the connection without a word.
    if (c.tls && c.cert_pem.empty() && lower.find("socket closed") != std::string::npos) {
      return "the server closed the connection during TLS: if it wants a client certificate "
             "(mutual TLS), give --client-cert FILE and --client-key FILE";
    }
    if (c.tls && tls_failure) {
      return "TLS failed: the server's certificate must be signed by " +
             (c.ca_source.empty() ? std::string("a CA of the system's roots (--ca FILE names one)")
                                  : "the CA of " + c.ca_source) +
             " and name " +
             (c.server_name.empty() ? "the host of " + c.target : "'" + c.server_name + "'") +
             " (--tls-server-name NAME overrides the name)";
    }
    if (!c.tls && lower.find("refused") == std::string::npos) {
      return "if the server uses TLS, give --ca FILE (its CA) or --tls (the system's roots)";
    }
    return "";
  }

  // An in-band error of a StreamSession response.
  int PrintStatus(const google::rpc::Status& s) { return PrintStatus(s.code(), s.message(), s); }

  // --track T (a built-in track) or --csv FILE (an upload named by --track, else the path).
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
      t->set_track(Name("tracks", a.required("track")));
    }
  }

  // --surface S as "surfaces/S", when given (else the request's default: tarmac, or for an
  // evaluate job the policy run's surface).
  static void Surface(Args& a, std::string* surface) {
    if (a.has("surface")) *surface = Name("surfaces", a.str("surface"));
  }

  // --kind plan|train|evaluate, when given.
  static pb::JobKind Kind(Args& a) {
    if (!a.has("kind")) return pb::JOB_KIND_UNSPECIFIED;
    return pb::JobKind(ParseWord(pb::JobKind_descriptor(), "JOB_KIND_", "kind", a.str("kind")));
  }

  // One line per job (ListJobs): "jobs/3  train  running  42%  CREATED  runs/5  alice
  // slurm:1234 RUNNING node1  RESULT  PROGRESS".
  void PrintJob(const pb::Job& j) {
    if (json_) {
      std::cout << Json(j) << "\n";
      return;
    }
    std::cout << j.name() << "  " << KindWord(j.kind()) << "  " << StateWord(j.state()) << "  "
              << Percent(j) << "%  " << LocalTime(j.create_time()) << "  " << j.run() << "  "
              << Or(j.principal()) << "  " << ExecutionColumn(j.execution());
    const std::string result = ResultText(j);
    if (!result.empty()) std::cout << "  " << result;
    if (!j.progress_text().empty()) std::cout << "  " << j.progress_text();
    std::cout << "\n";
  }

  // A job in full (GetJob, CreateJob).
  void ShowJob(const pb::Job& j) {
    if (json_) {
      std::cout << Json(j) << "\n";
      return;
    }
    auto row = [](const std::string& k, const std::string& v) {
      std::cout << std::left << std::setw(12) << k << v << "\n";
    };
    row("name", j.name());
    row("kind", KindWord(j.kind()));
    row("state", StateWord(j.state()));
    row("experiment", j.experiment());
    row("run", j.run());
    row("principal", Or(j.principal()));
    if (const std::string where = ExecutionText(j.execution(), std::time(nullptr));
        !where.empty()) {
      row("executor", where);
    }
    if (const std::string surface = RunSurface(j); !surface.empty()) row("surface", surface);
    if (!j.request_id().empty()) row("request id", j.request_id());
    row("progress", std::to_string(Percent(j)) + "%" +
                        (j.progress_text().empty() ? "" : "  " + j.progress_text()));
    row("created", LocalTime(j.create_time()));
    row("started", LocalTime(j.start_time()));
    row("ended", LocalTime(j.end_time()));
    if (j.has_spec()) row("spec", SpecText(j.spec()));
    const std::string result = ResultText(j);
    if (!result.empty()) row(j.has_error() ? "error" : "result", result);
  }

  // The surface of a job's run ("surfaces/gravel"), for the text of a job: a spec leaves the
  // default surface unset, and only the run says which one the server chose. "" when the run
  // cannot be read; the job prints without the line then.
  std::string RunSurface(const pb::Job& j) {
    if (j.run().empty()) return "";
    grpc::ClientContext ctx;
    driftctl::Authorize(connection_, &ctx);
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    pb::GetRunRequest r;
    r.set_name(j.run());
    pb::Run run;
    return runs_->GetRun(&ctx, r, &run).ok() ? run.surface() : "";
  }

  // --cpus N, --memory-mib N, --time-limit T into the spec's resources, each when given (a zero
  // too: the server checks the ranges).
  static void Resources(Args& a, pb::JobSpec* spec) {
    if (auto v = a.int32("cpus")) spec->mutable_resources()->set_cpus(*v);
    if (auto v = a.int64("memory-mib")) spec->mutable_resources()->set_memory_mib(*v);
    if (a.has("time-limit")) {
      spec->mutable_resources()->set_time_limit_s(
          DurationSeconds("time-limit", a.str("time-limit")));
    }
  }

  // Creates the job with the flags every submit takes (--experiment, --request-id, the resources,
  // --detach), then prints its name (detached) or waits for it with a progress bar and prints its
  // end.
  int Submit(Args& a, pb::CreateJobRequest& r) {
    Resources(a, r.mutable_job()->mutable_spec());
    if (a.has("experiment"))
      r.mutable_job()->set_experiment(Name("experiments", a.str("experiment")));
    if (a.has("request-id")) r.mutable_job()->set_request_id(a.str("request-id"));
    const bool detach = a.on("detach");
    a.Done();
    pb::Job job;
    if (int rc =
            Call([&](auto* c, auto& q, auto* o) { return jobs_->CreateJob(c, q, o); }, r, &job)) {
      return rc;
    }
    if (detach) {
      if (json_) {
        std::cout << Json(job) << "\n";
      } else {
        std::cout << job.name() << "\n";
      }
      return 0;
    }
    return Watch(job.name(), 0, /*print_events=*/false);
  }

  // Follows a job to its end: the events (print_events; a line "#SEQ executor slurm:1234 RUNNING
  // node1" each time a cluster job's batch job, state or node changes) or a progress bar on a
  // terminal, then the final job. Returns 3 unless it succeeded.
  int Watch(const std::string& name, int64_t after, bool print_events) {
    const bool tty = isatty(STDERR_FILENO);
    int64_t seq = after;
    std::string where;  // The executor column last printed.
    for (int attempt = 0;; ++attempt) {
      grpc::ClientContext ctx;
      driftctl::Authorize(connection_, &ctx);
      pb::WatchJobRequest req;
      req.set_name(name);
      req.set_after_sequence(seq);
      auto reader = jobs_->WatchJob(&ctx, req);
      pb::JobEvent e;
      while (reader->Read(&e)) {
        seq = e.sequence();
        attempt = 0;
        if (print_events && json_) std::cout << Json(e) << std::endl;
        if (!e.has_job()) continue;
        const pb::Job& j = e.job();
        if (print_events && !json_) {
          const std::string now_where = ExecutionColumn(j.execution());
          if (now_where != where && j.execution().executor() != "local" && now_where != "-") {
            std::cout << "#" << e.sequence() << " executor " << now_where << std::endl;
          }
          where = now_where;
          std::cout << "#" << e.sequence() << " " << StateWord(j.state()) << " " << Percent(j)
                    << "% " << j.progress_text() << std::endl;
        } else if (!print_events && tty) {
          const int width = 30;
          const int filled = Percent(j) * width / 100;
          // Before the body reports progress, a cluster job's batch job and state ("slurm:1234
          // PENDING (Priority)").
          const std::string text = !j.progress_text().empty() || j.execution().executor() == "local"
                                       ? j.progress_text()
                                       : ExecutionColumn(j.execution());
          std::cerr << "\r[" << std::string(filled, '#') << std::string(width - filled, '.') << "] "
                    << std::setw(3) << Percent(j) << "% " << (text == "-" ? "" : text.substr(0, 60))
                    << "\033[K" << std::flush;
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
    // The final state, with its spec (a watcher may join after the end).
    pb::GetJobRequest g;
    g.set_name(name);
    pb::Job last;
    if (int rc =
            Call([&](auto* c, auto& q, auto* o) { return jobs_->GetJob(c, q, o); }, g, &last)) {
      return rc;
    }
    if (!print_events) ShowJob(last);
    if (last.state() == pb::JOB_STATE_SUCCEEDED) return 0;
    std::cerr << "driftctl: " << last.name() << " " << StateWord(last.state());
    if (last.has_error()) std::cerr << ": " << last.error().message();
    std::cerr << "\n";
    return 3;
  }

  int Plan(const std::vector<std::string>& rest) {
    Args a(rest, {"detach"});
    pb::CreateJobRequest r;
    pb::PlanJobSpec* p = r.mutable_job()->mutable_spec()->mutable_plan();
    Track(a, p->mutable_track());
    Surface(a, p->mutable_surface());
    if (auto v = a.real("ds")) p->set_ds_m(*v);
    if (auto v = a.real("mu")) p->set_mu(*v);
    if (auto v = a.real("max-speed")) p->set_max_speed_mps(*v);
    if (auto v = a.real("margin")) p->set_boundary_margin_m(*v);
    if (auto v = a.int32("max-iterations")) p->set_max_outer_iterations(*v);
    if (auto v = a.int32("threads")) p->set_threads(*v);
    return Submit(a, r);
  }

  int Train(const std::vector<std::string>& rest) {
    Args a(rest, {"detach", "until-lap", "overlap", "allow-surface-mismatch"});
    pb::CreateJobRequest r;
    pb::TrainJobSpec* t = r.mutable_job()->mutable_spec()->mutable_train();
    // A resumed run keeps its own preset and track (and the rest of its spec): they may be left
    // out, and the server refuses them when they differ.
    const bool resume = a.has("resume");
    if (resume) t->set_resume_run(Name("runs", a.str("resume")));
    if (!resume || a.has("preset")) {
      t->set_preset(pb::Preset(
          ParseWord(pb::Preset_descriptor(), "PRESET_", "preset", a.required("preset"))));
    }
    if (!resume || a.has("track") || a.has("csv")) Track(a, t->mutable_track());
    Surface(a, t->mutable_surface());
    if (a.has("plan-id")) t->set_reference_plan(Name("plans", a.str("plan-id")));
    t->set_allow_surface_mismatch(a.on("allow-surface-mismatch"));
    if (auto v = a.int32("episodes")) t->set_episodes(*v);
    if (a.has("stages")) {
      const std::string s = a.str("stages");
      int m = 0, p = 0;
      char extra = 0;
      if (std::sscanf(s.c_str(), "%d,%d%c", &m, &p, &extra) != 2) {
        throw Usage{"--stages needs M,P (two whole numbers), not '" + s + "'"};
      }
      t->set_stage2_episode(m);
      t->set_stage3_episode(p);
    }
    if (auto v = a.uint64("seed")) t->set_seed(*v);
    if (auto v = a.int32("checkpoint-every")) t->set_checkpoint_every(*v);
    if (auto v = a.int64("max-env-steps")) t->set_max_env_steps(*v);
    if (a.has("max-train-time")) {
      t->set_max_train_time_s(
          static_cast<double>(DurationSeconds("max-train-time", a.str("max-train-time"))));
    }
    t->set_until_lap(a.on("until-lap"));
    t->set_overlap(a.on("overlap"));
    return Submit(a, r);
  }

  int Evaluate(const std::vector<std::string>& rest) {
    Args a(rest, {"detach", "classical", "nmpc", "centreline", "allow-surface-mismatch"});
    pb::CreateJobRequest r;
    pb::EvaluateJobSpec* e = r.mutable_job()->mutable_spec()->mutable_evaluate();
    if (a.has("classical") + a.has("run") + a.has("nmpc") != 1) {
      throw Usage{"give exactly one of --run RUN, --classical or --nmpc"};
    }
    if (a.on("classical")) {
      e->set_classical(true);
    } else if (a.on("nmpc")) {
      e->set_nmpc(true);
    } else {
      e->set_policy_run(Name("runs", a.str("run")));
    }
    Track(a, e->mutable_track());
    Surface(a, e->mutable_surface());
    if (a.has("plan-id")) e->set_reference_plan(Name("plans", a.str("plan-id")));
    e->set_allow_surface_mismatch(a.on("allow-surface-mismatch"));
    e->set_centreline(a.on("centreline"));
    if (auto v = a.int32("laps")) e->set_laps(*v);
    if (auto v = a.uint64("seed")) e->set_seed(*v);
    if (auto v = a.real("randomisation")) e->set_randomisation(*v);
    if (a.has("checkpoint")) {
      const std::string c = a.str("checkpoint");
      if (c != "best" && c != "latest") throw Usage{"--checkpoint is best or latest"};
      e->set_policy_checkpoint(c == "best" ? pb::POLICY_CHECKPOINT_BEST
                                           : pb::POLICY_CHECKPOINT_LATEST);
    }
    return Submit(a, r);
  }

  int Jobs(const std::vector<std::string>& rest) {
    if (rest.empty()) throw Usage{"jobs needs list, show, watch or cancel"};
    const std::string sub = rest[0];
    Args a(std::vector<std::string>(rest.begin() + 1, rest.end()), {});
    if (sub == "list") {
      pb::ListJobsRequest r;
      r.set_kind(Kind(a));
      if (a.has("state")) {
        r.set_state(pb::JobState(
            ParseWord(pb::JobState_descriptor(), "JOB_STATE_", "state", a.str("state"))));
      }
      if (a.has("experiment")) r.set_experiment(Name("experiments", a.str("experiment")));
      a.Done();
      if (!a.positional().empty()) throw Usage{"jobs list takes no arguments"};
      do {
        pb::ListJobsResponse resp;
        if (int rc = Call([&](auto* c, auto& q, auto* o) { return jobs_->ListJobs(c, q, o); }, r,
                          &resp)) {
          return rc;
        }
        for (const pb::Job& j : resp.jobs()) PrintJob(j);
        r.set_page_token(resp.next_page_token());
      } while (!r.page_token().empty());
      return 0;
    }
    if (sub != "show" && sub != "watch" && sub != "cancel") {
      throw Usage{"jobs needs list, show, watch or cancel"};
    }
    const std::optional<int64_t> after = sub == "watch" ? a.int64("after") : std::nullopt;
    a.Done();
    if (a.positional().size() != 1) throw Usage{"jobs " + sub + " needs one job (3 or jobs/3)"};
    const std::string name = Name("jobs", a.positional()[0]);
    if (sub == "watch") return Watch(name, after.value_or(0), /*print_events=*/true);
    pb::Job j;
    if (sub == "show") {
      pb::GetJobRequest r;
      r.set_name(name);
      if (int rc = Call([&](auto* c, auto& q, auto* o) { return jobs_->GetJob(c, q, o); }, r, &j)) {
        return rc;
      }
    } else {
      pb::CancelJobRequest r;
      r.set_name(name);
      if (int rc =
              Call([&](auto* c, auto& q, auto* o) { return jobs_->CancelJob(c, q, o); }, r, &j)) {
        return rc;
      }
    }
    ShowJob(j);
    return 0;
  }

  void PrintLap(const pb::Lap& l) {
    if (json_) {
      std::cout << Json(l) << "\n";
      return;
    }
    const pb::LapStatistics& s = l.statistics();
    std::cout << l.name() << "  " << l.run() << "  " << l.track() << "  " << Or(l.surface()) << "  "
              << l.method() << "  "
              << (l.completed() ? Fixed(l.lap_time_s(), 3) + " s " : std::string())
              << EndWord(l.end_reason()) << "  sideslip max " << Fixed(s.sideslip_max_deg(), 2)
              << " deg  speed max/avg " << Fixed(s.speed_max_mps(), 2) << "/"
              << Fixed(s.speed_avg_mps(), 2) << " m/s  offset max/avg "
              << Fixed(s.offset_max_m(), 2) << "/" << Fixed(s.offset_avg_m(), 2) << " m\n";
  }

  // Where an exported trace goes (stdout, or `path` opened into *file), after checking that the
  // trace is whole; null with the reason on stderr otherwise.
  static std::ostream* TraceOutput(const pb::Trace& t, const std::string& what,
                                   const std::string& path, std::ofstream* file) {
    if (static_cast<int64_t>(t.values_size()) !=
        static_cast<int64_t>(t.rows()) * t.columns_size()) {
      std::cerr << "driftctl: " << what << " has " << t.values_size() << " values for " << t.rows()
                << " rows x " << t.columns_size() << " columns\n";
      return nullptr;
    }
    if (path.empty()) return &std::cout;
    file->open(path);
    if (!*file) {
      std::cerr << "driftctl: cannot write " << path << "\n";
      return nullptr;
    }
    return file;
  }

  int Laps(const std::vector<std::string>& rest) {
    if (rest.empty()) throw Usage{"laps needs list, show or export"};
    const std::string sub = rest[0];
    Args a(std::vector<std::string>(rest.begin() + 1, rest.end()), {"completed"});
    if (sub == "list") {
      pb::ListLapsRequest r;
      // Laps name their track as driven ("senato", or an upload's csv_name).
      std::string track = a.str("track");
      if (track.rfind("tracks/", 0) == 0) track = track.substr(7);
      r.set_track(track);
      Surface(a, r.mutable_surface());
      r.set_method(a.str("method"));
      if (a.has("run")) r.set_run(Name("runs", a.str("run")));
      if (auto v = a.real("max-time")) r.set_max_lap_time_s(*v);
      r.set_completed_only(a.on("completed"));
      a.Done();
      if (!a.positional().empty()) throw Usage{"laps list takes no arguments"};
      do {
        pb::ListLapsResponse resp;
        if (int rc = Call([&](auto* c, auto& q, auto* o) { return laps_->ListLaps(c, q, o); }, r,
                          &resp)) {
          return rc;
        }
        for (const pb::Lap& l : resp.laps()) PrintLap(l);
        r.set_page_token(resp.next_page_token());
      } while (!r.page_token().empty());
      return 0;
    }
    if (sub != "show" && sub != "export") throw Usage{"laps needs list, show or export"};
    const std::string out_path = sub == "export" ? a.str("out") : "";
    a.Done();
    if (a.positional().size() != 1) throw Usage{"laps " + sub + " needs one lap (9 or laps/9)"};
    pb::GetLapRequest r;
    r.set_name(Name("laps", a.positional()[0]));
    pb::Lap lap;
    if (int rc = Call([&](auto* c, auto& q, auto* o) { return laps_->GetLap(c, q, o); }, r, &lap)) {
      return rc;
    }
    const pb::Trace& t = lap.trace();
    if (sub == "show") {
      pb::Lap summary = lap;
      summary.clear_trace();
      PrintLap(summary);
      if (!json_) {
        std::cout << "created " << LocalTime(lap.create_time()) << "\ntrace: " << t.rows()
                  << " steps, columns";
        for (const std::string& c : t.columns()) std::cout << " " << c;
        std::cout << "\n";
      }
      return 0;
    }
    std::ofstream file;
    std::ostream* sink = TraceOutput(t, lap.name() + ": the trace", out_path, &file);
    if (sink == nullptr) return 1;
    std::ostream& out = *sink;
    for (int c = 0; c < t.columns_size(); ++c) out << (c ? "," : "") << t.columns(c);
    out << "\n" << std::setprecision(10);
    for (int i = 0; i < t.rows(); ++i) {
      for (int c = 0; c < t.columns_size(); ++c) {
        out << (c ? "," : "") << t.values(c * t.rows() + i);
      }
      out << "\n";
    }
    return 0;
  }

  void PrintRun(const pb::Run& run) {
    if (json_) {
      std::cout << Json(run) << "\n";
      return;
    }
    std::cout << run.name() << "  " << run.experiment() << "  " << KindWord(run.kind()) << "  "
              << Or(run.surface()) << "  " << StateWord(run.state()) << "  " << run.job() << "  "
              << LocalTime(run.create_time());
    for (const auto& [k, v] :
         std::map<std::string, std::string>(run.params().begin(), run.params().end())) {
      std::cout << "  " << k << "=" << v;
    }
    std::cout << "\n";
  }

  // A run in full: its settings, spec, params and latest metrics.
  void ShowRun(const pb::Run& run) {
    if (json_) {
      std::cout << Json(run) << "\n";
      return;
    }
    auto row = [](const std::string& k, const std::string& v) {
      std::cout << std::left << std::setw(14) << k << v << "\n";
    };
    row("name", run.name());
    row("experiment", run.experiment());
    row("kind", KindWord(run.kind()));
    row("surface", Or(run.surface()));
    row("state", StateWord(run.state()));
    row("job", run.job());
    row("seed", std::to_string(run.seed()));
    row("code version", run.code_version());
    row("created", LocalTime(run.create_time()));
    row("started", LocalTime(run.start_time()));
    row("ended", LocalTime(run.end_time()));
    if (run.kind() == pb::JOB_KIND_TRAIN) {
      row("checkpoint", run.has_checkpoint() ? "episode " + std::to_string(run.checkpoint_episode())
                                             : std::string("none"));
    }
    if (run.has_error()) {
      row("error", CodeWords(run.error().code()) + ": " + run.error().message());
    }
    if (run.has_spec()) row("spec", SpecText(run.spec()));
    std::cout << "params\n";
    for (const auto& [k, v] :
         std::map<std::string, std::string>(run.params().begin(), run.params().end())) {
      std::cout << "  " << std::left << std::setw(30) << k << v << "\n";
    }
    std::cout << "latest metrics\n";
    for (const auto& [k, v] :
         std::map<std::string, double>(run.latest_metrics().begin(), run.latest_metrics().end())) {
      std::cout << "  " << std::left << std::setw(30) << k << Num(v, 8) << "\n";
    }
  }

  int GetRun(const std::string& typed, pb::Run* run) {
    pb::GetRunRequest r;
    r.set_name(Name("runs", typed));
    return Call([&](auto* c, auto& q, auto* o) { return runs_->GetRun(c, q, o); }, r, run);
  }

  // runs metrics RUN KEY: the history of one stored metric, as text columns, CSV or JSON.
  int RunMetrics(Args& a) {
    pb::GetMetricHistoryRequest r;
    const bool csv = a.on("csv");
    if (auto v = a.int32("max-points")) r.set_max_points(*v);
    a.Done();
    if (a.positional().size() != 2) throw Usage{"runs metrics needs a run and a metric key"};
    r.set_run(Name("runs", a.positional()[0]));
    r.set_key(a.positional()[1]);
    pb::GetMetricHistoryResponse h;
    if (int rc = Call([&](auto* c, auto& q, auto* o) { return runs_->GetMetricHistory(c, q, o); },
                      r, &h)) {
      return rc;
    }
    if (h.total_points() == 0) {
      // Name the keys the run has, so that a typo is one look away.
      pb::Run run;
      if (int rc = GetRun(r.run(), &run)) return rc;
      std::string keys;
      for (const auto& [k, v] : run.latest_metrics()) keys += (keys.empty() ? "" : ", ") + k;
      std::cerr << "driftctl: " << r.run() << " has no metric '" << r.key() << "'"
                << (keys.empty() ? std::string(" (it has none yet)") : " (it has: " + keys + ")")
                << "\n";
      return 1;
    }
    if (json_) {
      std::cout << Json(h) << std::endl;
      return 0;
    }
    if (csv) {
      std::cout << "step,wall_time_s," << r.key() << "\n";
      for (int i = 0; i < h.steps_size(); ++i) {
        std::cout << h.steps(i) << "," << Num(h.wall_time_s(i), 9) << "," << Num(h.values(i), 9)
                  << "\n";
      }
      return 0;
    }
    std::cout << std::left << std::setw(12) << "step" << std::setw(16) << "wall time s" << r.key()
              << "\n";
    for (int i = 0; i < h.steps_size(); ++i) {
      std::cout << std::setw(12) << h.steps(i) << std::setw(16) << Num(h.wall_time_s(i))
                << Num(h.values(i)) << "\n";
    }
    if (h.steps_size() < h.total_points()) {
      std::cout << "(" << h.steps_size() << " bucket means of " << h.total_points()
                << " points; --max-points 0 for all)\n";
    }
    return 0;
  }

  int Runs(const std::vector<std::string>& rest) {
    if (rest.empty()) throw Usage{"runs needs list, show, compare or metrics"};
    const std::string sub = rest[0];
    Args a(std::vector<std::string>(rest.begin() + 1, rest.end()), {"csv"});
    if (sub == "metrics") return RunMetrics(a);
    if (sub == "list") {
      pb::ListRunsRequest r;
      if (a.has("experiment")) r.set_experiment(Name("experiments", a.str("experiment")));
      r.set_kind(Kind(a));
      a.Done();
      if (!a.positional().empty()) throw Usage{"runs list takes no arguments"};
      do {
        pb::ListRunsResponse resp;
        if (int rc = Call([&](auto* c, auto& q, auto* o) { return runs_->ListRuns(c, q, o); }, r,
                          &resp)) {
          return rc;
        }
        for (const pb::Run& run : resp.runs()) PrintRun(run);
        r.set_page_token(resp.next_page_token());
      } while (!r.page_token().empty());
      return 0;
    }
    if (sub == "show") {
      a.Done();
      if (a.positional().size() != 1) throw Usage{"runs show needs one run (5 or runs/5)"};
      pb::Run run;
      if (int rc = GetRun(a.positional()[0], &run)) return rc;
      ShowRun(run);
      return 0;
    }
    if (sub != "compare") throw Usage{"runs needs list, show, compare or metrics"};
    a.Done();
    if (a.positional().size() < 2) throw Usage{"runs compare needs two or more runs"};
    std::vector<pb::Run> runs;
    for (const std::string& typed : a.positional()) {
      pb::Run run;
      if (int rc = GetRun(typed, &run)) return rc;
      runs.push_back(run);
    }
    if (json_) {
      for (const pb::Run& r : runs) PrintRun(r);
      return 0;
    }
    // One row per param and latest metric, one column per run.
    std::map<std::string, std::vector<std::string>> rows;
    for (size_t i = 0; i < runs.size(); ++i) {
      for (const auto& [k, v] : runs[i].params()) {
        rows["param " + k].resize(runs.size());
        rows["param " + k][i] = v;
      }
      for (const auto& [k, v] : runs[i].latest_metrics()) {
        rows["metric " + k].resize(runs.size());
        rows["metric " + k][i] = Num(v);
      }
    }
    std::cout << std::left << std::setw(32) << "";
    for (const pb::Run& r : runs) std::cout << std::setw(16) << r.name();
    std::cout << "\n" << std::setw(32) << "kind";
    for (const pb::Run& r : runs) std::cout << std::setw(16) << KindWord(r.kind());
    std::cout << "\n" << std::setw(32) << "state";
    for (const pb::Run& r : runs) std::cout << std::setw(16) << StateWord(r.state());
    std::cout << "\n";
    for (auto& [k, vals] : rows) {
      vals.resize(runs.size());
      std::cout << std::setw(32) << k;
      for (const std::string& v : vals) std::cout << std::setw(16) << (v.empty() ? "-" : v);
      std::cout << "\n";
    }
    return 0;
  }

  // One line per plan: "plans/3  runs/2  senato  surfaces/gravel  30.910 s  converged  closed".
  void PrintPlan(const pb::Plan& p) {
    if (json_) {
      std::cout << Json(p) << "\n";
      return;
    }
    std::cout << p.name() << "  " << p.run() << "  " << p.track() << "  " << Or(p.surface()) << "  "
              << Fixed(p.lap_time_s(), 3) << " s  "
              << (p.converged() ? "converged" : "not converged") << "  "
              << (p.closed() ? "closed" : "open") << "  " << LocalTime(p.create_time()) << "\n";
  }

  // The plan in the CSV `driftlabd plan --out` writes (the header Reference::LoadPlanCsv reads:
  // track, closedness, lap time, the surface and friction), so that `driftlabd train --plan` and
  // `driftlabd evaluate --plan` take it.
  int ExportPlan(const pb::Plan& plan, const std::string& out_path) {
    const pb::Trace& t = plan.nodes();
    static const char* kColumns[] = {"s_m",
                                     "x_m",
                                     "y_m",
                                     "yaw_rad",
                                     "speed_mps",
                                     "sideslip_rad",
                                     "yaw_rate_radps",
                                     "offset_m",
                                     "heading_error_rad",
                                     "steer_rad",
                                     "slip_ratio",
                                     "time_s"};
    std::vector<int> at;
    for (const char* name : kColumns) {
      int found = -1;
      for (int c = 0; c < t.columns_size(); ++c) found = t.columns(c) == name ? c : found;
      if (found < 0) {
        std::cerr << "driftctl: " << plan.name() << ": the plan has no column " << name << "\n";
        return 1;
      }
      at.push_back(found);
    }
    std::ofstream file;
    std::ostream* sink = TraceOutput(t, plan.name() + ": the nodes", out_path, &file);
    if (sink == nullptr) return 1;
    std::ostream& out = *sink;
    std::string surface = plan.surface();
    if (surface.rfind("surfaces/", 0) == 0) surface = surface.substr(9);
    out << std::setprecision(10) << "# driftlab plan: track " << plan.track() << ", "
        << (plan.closed() ? "closed" : "open") << ", lap time " << plan.lap_time_s() << " s\n"
        << "# summary: {\"plan\":\"" << plan.name() << "\",\"surface\":\"" << surface
        << "\",\"mu\":" << plan.summary().mu()
        << ",\"converged\":" << (plan.converged() ? "true" : "false") << "}\n# ";
    for (size_t c = 0; c < at.size(); ++c) out << (c ? "," : "") << kColumns[c];
    out << "\n";
    for (int i = 0; i < t.rows(); ++i) {
      for (size_t c = 0; c < at.size(); ++c) {
        out << (c ? "," : "") << t.values(at[c] * t.rows() + i);
      }
      out << "\n";
    }
    return out ? 0 : 1;
  }

  int Plans(const std::vector<std::string>& rest) {
    if (rest.empty()) throw Usage{"plans needs list, show or export"};
    const std::string sub = rest[0];
    Args a(std::vector<std::string>(rest.begin() + 1, rest.end()), {});
    if (sub == "list") {
      pb::ListPlansRequest r;
      // Plans name their track as planned ("senato", or an upload's csv_name).
      std::string track = a.str("track");
      if (track.rfind("tracks/", 0) == 0) track = track.substr(7);
      r.set_track(track);
      Surface(a, r.mutable_surface());
      a.Done();
      if (!a.positional().empty()) throw Usage{"plans list takes no arguments"};
      do {
        pb::ListPlansResponse resp;
        if (int rc = Call([&](auto* c, auto& q, auto* o) { return plans_->ListPlans(c, q, o); }, r,
                          &resp)) {
          return rc;
        }
        for (const pb::Plan& p : resp.plans()) PrintPlan(p);
        r.set_page_token(resp.next_page_token());
      } while (!r.page_token().empty());
      return 0;
    }
    if (sub != "show" && sub != "export") throw Usage{"plans needs list, show or export"};
    const std::string out_path = sub == "export" ? a.str("out") : "";
    a.Done();
    if (a.positional().size() != 1) {
      throw Usage{"plans " + sub + " needs one plan (7 or plans/7)"};
    }
    pb::GetPlanRequest r;
    r.set_name(Name("plans", a.positional()[0]));
    pb::Plan plan;
    if (int rc =
            Call([&](auto* c, auto& q, auto* o) { return plans_->GetPlan(c, q, o); }, r, &plan)) {
      return rc;
    }
    if (sub == "export") return ExportPlan(plan, out_path);
    // The nodes are `laps export` material (the plan's lap); show prints the plan without them.
    plan.clear_nodes();
    if (json_) {
      PrintPlan(plan);
      return 0;
    }
    const pb::PlanSummary& s = plan.summary();
    auto row = [](const std::string& k, const std::string& v) {
      std::cout << std::left << std::setw(18) << k << v << "\n";
    };
    row("name", plan.name());
    row("run", plan.run());
    row("track", plan.track() + (plan.closed() ? " (closed)" : " (open)"));
    row("surface", Or(plan.surface()));
    row("lap time", Fixed(plan.lap_time_s(), 3) + " s" +
                        (plan.converged() ? "  converged" : "  not converged"));
    row("created", LocalTime(plan.create_time()));
    row("termination", s.termination());
    row("iterations", std::to_string(s.outer_iterations()) + " outer, " +
                          std::to_string(s.inner_iterations()) + " inner, " +
                          Fixed(s.solve_time_s(), 2) + " s");
    row("grid", std::to_string(s.nodes()) + " nodes, ds " + Num(s.ds_m()) + " m (spacing " +
                    Num(s.grid_spacing_m()) + " m)");
    row("mu", Num(s.mu()));
    row("slip ratio", "[" + Num(s.min_slip_ratio()) + ", " + Num(s.max_slip_ratio()) + "]");
    row("margin", Num(s.boundary_margin_m()) + " m");
    row("speed cap", Num(s.speed_cap_mps()) + " m/s");
    row("max speed", Fixed(s.max_speed_mps(), 2) + " m/s");
    row("sideslip", "max " + Fixed(s.max_sideslip_deg(), 2) + " deg, mean |.| " +
                        Fixed(s.mean_abs_sideslip_deg(), 2) + " deg");
    row("point-mass bound", Fixed(s.point_mass_lap_time_s(), 3) + " s");
    return 0;
  }

  // One line per surface: "surfaces/gravel  mu 0.6  B 6.5 C 1.5 E 0.95  peak slip 0.17  slip
  // ratio [-0.3, 0.3]  description".
  void PrintSurface(const pb::Surface& s) {
    if (json_) {
      std::cout << Json(s) << "\n";
      return;
    }
    std::cout << std::left << std::setw(18) << s.name() << "mu " << Num(s.mu(), 4) << "  B "
              << Num(s.stiffness_b(), 4) << " C " << Num(s.shape_c(), 4) << " E "
              << Num(s.curvature_e(), 4) << "  peak slip " << Num(s.peak_slip(), 4)
              << "  slip ratio [" << Num(s.min_slip_ratio(), 4) << ", "
              << Num(s.max_slip_ratio(), 4) << "]  " << s.description() << "\n";
  }

  int Surfaces(const std::vector<std::string>& rest) {
    const bool show = !rest.empty() && rest[0] == "show";
    Args a(std::vector<std::string>(rest.begin() + (show ? 1 : 0), rest.end()), {});
    a.Done();
    if (!show) {
      if (!a.positional().empty()) throw Usage{"surfaces takes no arguments, or show S"};
      pb::ListSurfacesResponse resp;
      if (int rc = Call([&](auto* c, auto& q, auto* o) { return surfaces_->ListSurfaces(c, q, o); },
                        pb::ListSurfacesRequest(), &resp)) {
        return rc;
      }
      for (const pb::Surface& s : resp.surfaces()) PrintSurface(s);
      return 0;
    }
    if (a.positional().size() != 1) {
      throw Usage{"surfaces show needs one surface (gravel or surfaces/gravel)"};
    }
    pb::GetSurfaceRequest r;
    r.set_name(Name("surfaces", a.positional()[0]));
    pb::Surface s;
    if (int rc = Call([&](auto* c, auto& q, auto* o) { return surfaces_->GetSurface(c, q, o); }, r,
                      &s)) {
      return rc;
    }
    if (json_) {
      PrintSurface(s);
      return 0;
    }
    auto row = [](const std::string& k, const std::string& v) {
      std::cout << std::left << std::setw(14) << k << v << "\n";
    };
    row("name", s.name());
    row("description", s.description());
    row("source", s.source());
    row("mu", Num(s.mu()));
    row("stiffness B", Num(s.stiffness_b()));
    row("shape C", Num(s.shape_c()));
    row("curvature E", Num(s.curvature_e()));
    row("peak slip", Num(s.peak_slip()));
    row("slip ratio", "[" + Num(s.min_slip_ratio()) + ", " + Num(s.max_slip_ratio()) + "]");
    return 0;
  }

  int Tracks(const std::vector<std::string>& rest) {
    Args a(rest, {});
    a.Done();
    if (!a.positional().empty()) throw Usage{"tracks takes no arguments"};
    pb::ListTracksRequest r;
    do {
      pb::ListTracksResponse resp;
      if (int rc = Call([&](auto* c, auto& q, auto* o) { return tracks_->ListTracks(c, q, o); }, r,
                        &resp)) {
        return rc;
      }
      for (const pb::Track& t : resp.tracks()) {
        if (json_) {
          std::cout << Json(t) << "\n";
          continue;
        }
        std::cout << std::left << std::setw(34) << t.name() << std::right << std::setw(9)
                  << Fixed(t.length_m(), 1) << " m  " << (t.closed() ? "closed" : "open") << "\n";
      }
      r.set_page_token(resp.next_page_token());
    } while (!r.page_token().empty());
    return 0;
  }

  int Info(const std::vector<std::string>& rest) {
    Args a(rest, {});
    a.Done();
    if (!a.positional().empty()) throw Usage{"info takes no arguments"};
    pb::ServerInfo info;
    if (int rc = Call([&](auto* c, auto& q, auto* o) { return info_->GetServerInfo(c, q, o); },
                      pb::GetServerInfoRequest(), &info)) {
      return rc;
    }
    if (json_) {
      std::cout << Json(info) << "\n";
    } else {
      std::cout << "driftlabd " << info.version() << " (" << info.build() << ")\n"
                << "started " << LocalTime(info.start_time()) << "\ndatabase "
                << Or(info.database()) << "\nworkers " << info.workers() << ", queue limit "
                << info.queue_limit()
                << (info.executor().empty() ? std::string() : "\nexecutor " + info.executor())
                << "\nsessions " << info.open_sessions() << "/" << info.max_sessions() << "\n"
                << "tls " << (info.tls() ? "on" : "off") << ", tokens "
                << (info.tokens() ? "required" : "off") << "\nprincipal " << Or(info.principal())
                << (info.scope().empty() ? std::string() : " (scope " + info.scope() + ")") << "\n";
      if (info.max_queued_jobs_per_principal() > 0 || info.max_sessions_per_principal() > 0) {
        std::cout << "per principal " << info.max_queued_jobs_per_principal() << " queued jobs, "
                  << info.max_sessions_per_principal() << " sessions\n";
      }
    }
    return 0;
  }

  // A session stepped from stdin. Resets and steps go over one StreamSession call (one Write,
  // then one Read, per line), or with --unary one ResetSession/StepSession call each; both print
  // the same lines.
  int Sim(const std::vector<std::string>& rest) {
    Args a(rest, {"classical-env", "auto-reset", "random-start", "action-latency", "randomise",
                  "unary", "allow-surface-mismatch"});
    pb::CreateSessionRequest c;
    pb::SessionConfig* cfg = c.mutable_session()->mutable_config();
    Track(a, cfg->mutable_track());
    Surface(a, cfg->mutable_surface());
    if (a.has("plan-id")) cfg->set_reference_plan(Name("plans", a.str("plan-id")));
    cfg->set_allow_surface_mismatch(a.on("allow-surface-mismatch"));
    if (a.has("preset")) {
      cfg->set_preset(
          pb::Preset(ParseWord(pb::Preset_descriptor(), "PRESET_", "preset", a.str("preset"))));
    }
    if (auto v = a.int32("envs")) cfg->set_num_envs(*v);
    if (auto v = a.uint64("seed")) cfg->set_seed(*v);
    if (auto v = a.int32("max-steps")) cfg->set_max_steps(*v);
    cfg->set_classical_env(a.on("classical-env"));
    cfg->set_auto_reset(a.on("auto-reset"));
    cfg->set_random_start(a.on("random-start"));
    cfg->set_action_latency(a.on("action-latency"));
    cfg->set_randomise(a.on("randomise"));
    const bool unary = a.on("unary");
    a.Done();
    if (!a.positional().empty()) throw Usage{"sim takes no arguments; steps come on stdin"};
    pb::Session session;
    if (int rc = Call([&](auto* x, auto& q, auto* o) { return sessions_->CreateSession(x, q, o); },
                      c, &session)) {
      return rc;
    }
    std::cout << Json(session) << std::endl;

    grpc::ClientContext stream_ctx;
    driftctl::Authorize(connection_, &stream_ctx);
    std::unique_ptr<grpc::ClientReaderWriter<pb::SessionRequest, pb::SessionResponse>> stream;
    if (!unary) stream = sessions_->StreamSession(&stream_ctx);
    bool stream_open = !unary;
    // One request and its answer; prints the answer's message or its error.
    auto exchange = [&](const pb::SessionRequest& req) -> int {
      if (unary) {
        if (req.has_reset()) {
          pb::ResetSessionResponse resp;
          int rc = Call([&](auto* x, auto& q, auto* o) { return sessions_->ResetSession(x, q, o); },
                        req.reset(), &resp);
          if (!rc) std::cout << Json(resp) << std::endl;
          return rc;
        }
        pb::StepSessionResponse resp;
        int rc = Call([&](auto* x, auto& q, auto* o) { return sessions_->StepSession(x, q, o); },
                      req.step(), &resp);
        if (!rc) std::cout << Json(resp) << std::endl;
        return rc;
      }
      pb::SessionResponse resp;
      if (!stream->Write(req) || !stream->Read(&resp)) {
        stream_open = false;
        const grpc::Status st = stream->Finish();
        if (!st.ok()) return Failed(st);
        std::cerr << "driftctl: the server ended the session stream early\n";
        return 1;
      }
      switch (resp.response_case()) {
        case pb::SessionResponse::kError:
          return PrintStatus(resp.error());
        case pb::SessionResponse::kReset:
          if (req.has_reset()) {
            std::cout << Json(resp.reset()) << std::endl;
            return 0;
          }
          break;
        case pb::SessionResponse::kStep:
          if (req.has_step()) {
            std::cout << Json(resp.step()) << std::endl;
            return 0;
          }
          break;
        default:
          break;
      }
      std::cerr << "driftctl: the server answered a " << (req.has_reset() ? "reset" : "step")
                << " with " << Json(resp) << "\n";
      return 1;
    };
    auto reset = [&]() {
      pb::SessionRequest req;
      req.mutable_reset()->set_session(session.name());
      return exchange(req);
    };

    int rc = reset();
    std::string line;
    while (rc == 0 && std::getline(std::cin, line)) {
      while (!line.empty() && std::isspace(static_cast<unsigned char>(line.back())))
        line.pop_back();
      if (line.empty() || line[0] == '#') continue;
      if (line == "reset") {
        rc = reset();
        continue;
      }
      pb::SessionRequest req;
      pb::StepSessionRequest* s = req.mutable_step();
      s->set_session(session.name());
      std::istringstream in(line);
      std::string tok;
      while (in >> tok) {
        char* end = nullptr;
        const double v = std::strtod(tok.c_str(), &end);
        if (*end != '\0') {
          std::cerr << "driftctl: '" << tok
                    << "' is not a number (a step line holds envs x 2 numbers, or 'reset')\n";
          rc = 2;
          break;
        }
        s->add_actions(v);
      }
      if (rc) break;
      rc = exchange(req);
    }
    if (stream_open) {
      stream->WritesDone();
      const grpc::Status st = stream->Finish();
      if (rc == 0) rc = Failed(st);
    }
    pb::DeleteSessionRequest d;
    d.set_name(session.name());
    pb::DeleteSessionResponse dr;
    const int delete_rc =
        Call([&](auto* x, auto& q, auto* o) { return sessions_->DeleteSession(x, q, o); }, d, &dr);
    return rc ? rc : delete_rc;
  }

  // ----- studies -----------------------------------------------------------------------------

  static std::string CellWord(pb::StudyCellState s) {
    return Word(pb::StudyCellState_descriptor(), "STUDY_CELL_STATE_", s);
  }
  static std::string StudyWord(pb::StudyState s) {
    return Word(pb::StudyState_descriptor(), "STUDY_STATE_", s);
  }
  static std::vector<std::string> Split(const std::string& v, char sep) {
    std::vector<std::string> out;
    std::string item;
    std::istringstream in(v);
    while (std::getline(in, item, sep)) {
      if (!item.empty()) out.push_back(item);
    }
    return out;
  }

  // "mlt-tgrl senato gravel seed 2" (model-based cells have no seed).
  static std::string CellLabel(const pb::StudyCell& c) {
    std::string surface = c.surface();
    if (surface.rfind("surfaces/", 0) == 0) surface = surface.substr(9);
    return c.method() + " " + c.track() + " " + surface +
           (c.seed() ? " seed " + std::to_string(c.seed()) : std::string());
  }

  void PrintCell(int i, int n, const pb::StudyCell& c) {
    std::cout << "cell " << (i + 1) << "/" << n << " " << CellLabel(c) << ": "
              << CellWord(c.state());
    if (!c.jobs().empty() && (c.state() == pb::STUDY_CELL_STATE_TRAINING ||
                              c.state() == pb::STUDY_CELL_STATE_EVALUATING)) {
      std::cout << " (" << c.jobs(c.jobs_size() - 1) << ")";
    }
    if (c.state() == pb::STUDY_CELL_STATE_SUCCEEDED) {
      const pb::LapStatistics& s = c.statistics();
      std::cout << "  " << s.completed_laps() << "/" << s.laps() << " laps";
      if (s.completed_laps() > 0) std::cout << ", best " << Fixed(s.lap_time_min_s(), 3) << " s";
      if (c.env_steps() > 0) std::cout << ", " << c.env_steps() << " env steps";
    }
    if (c.has_error()) std::cout << "  " << c.error().message();
    std::cout << std::endl;
  }

  void ShowStudy(const pb::Study& st, bool cells) {
    if (json_) {
      std::cout << Json(st) << "\n";
      return;
    }
    std::cout << st.name() << "  " << StudyWord(st.state()) << "  " << st.cells_done() << "/"
              << st.cells_size() << " cells done  " << st.experiment()
              << (st.display_name().empty() ? "" : "  " + st.display_name()) << "\n";
    if (!cells) return;
    for (const pb::StudyReference& r : st.references()) {
      std::cout << "reference " << r.track() << " " << r.surface() << ": "
                << (r.plan().empty()
                        ? (r.has_error() ? "failed: " + r.error().message()
                                         : (r.job().empty() ? std::string("pending")
                                                            : "planning (" + r.job() + ")"))
                        : r.plan())
                << "\n";
    }
    for (int i = 0; i < st.cells_size(); ++i) PrintCell(i, st.cells_size(), st.cells(i));
  }

  int GetStudyOnce(const std::string& name, pb::Study* st) {
    pb::GetStudyRequest r;
    r.set_name(name);
    return Call([&](auto* c, auto& q, auto* o) { return studies_->GetStudy(c, q, o); }, r, st);
  }

  // Polls the study until it is no longer running, printing each cell as its state changes.
  // 0 when every cell succeeded, else 3.
  int WatchStudy(const std::string& name) {
    std::vector<int> last;
    std::string last_refs;
    for (int unreachable = 0;;) {
      pb::Study st;
      pb::GetStudyRequest r;
      r.set_name(name);
      grpc::ClientContext ctx;
      driftctl::Authorize(connection_, &ctx);
      ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
      grpc::Status status = studies_->GetStudy(&ctx, r, &st);
      if (!status.ok()) {
        // A server restart: the study goes on; so does the watch, for a while.
        if (status.error_code() == grpc::StatusCode::UNAVAILABLE && ++unreachable < 150) {
          sleep(2);
          continue;
        }
        return Failed(status);
      }
      unreachable = 0;
      last.resize(st.cells_size(), -1);
      for (int i = 0; i < st.cells_size(); ++i) {
        if (last[i] != st.cells(i).state()) {
          last[i] = st.cells(i).state();
          if (json_) {
            std::cout << Json(st.cells(i)) << std::endl;
          } else {
            PrintCell(i, st.cells_size(), st.cells(i));
          }
        }
      }
      if (st.state() != pb::STUDY_STATE_RUNNING) {
        if (!json_) ShowStudy(st, false);
        for (const pb::StudyCell& c : st.cells()) {
          if (c.state() != pb::STUDY_CELL_STATE_SUCCEEDED) return 3;
        }
        return 0;
      }
      sleep(2);
    }
  }

  int Study(const std::vector<std::string>& rest) {
    const char* subs = "study needs run, list, show, watch, cancel, resume, reevaluate or report";
    if (rest.empty()) throw Usage{subs};
    const std::string sub = rest[0];
    Args a(std::vector<std::string>(rest.begin() + 1, rest.end()), {"overlap", "detach"});
    if (sub == "run") {
      pb::CreateStudyRequest r;
      pb::Study* study = r.mutable_study();
      pb::StudySpec* spec = study->mutable_spec();
      if (a.positional().size() > 1) throw Usage{"study run takes at most one SPEC.json"};
      if (a.positional().size() == 1) {
        std::ifstream in(a.positional()[0]);
        if (!in) throw Usage{"cannot read " + a.positional()[0]};
        std::stringstream text;
        text << in.rdbuf();
        gp::util::JsonParseOptions o;
        const auto st = gp::util::JsonStringToMessage(text.str(), spec, o);
        if (!st.ok()) {
          throw Usage{a.positional()[0] +
                      " is not a StudySpec in proto JSON: " + std::string(st.message())};
        }
      }
      if (a.has("methods")) {
        spec->clear_methods();
        for (const std::string& m : Split(a.str("methods"), ',')) spec->add_methods(m);
      }
      if (a.has("tracks")) {
        spec->clear_tracks();
        for (const std::string& t : Split(a.str("tracks"), ',')) {
          pb::StudyTrack* track = spec->add_tracks();
          const size_t colon = t.find(':');
          track->mutable_track()->set_track(Name("tracks", t.substr(0, colon)));
          if (colon != std::string::npos) {
            const std::string n = t.substr(colon + 1);
            char* end = nullptr;
            const long seeds = std::strtol(n.c_str(), &end, 10);
            if (n.empty() || *end != '\0') {
              throw Usage{"--tracks: '" + t + "' needs TRACK or TRACK:SEEDS (a whole number)"};
            }
            track->set_seeds(static_cast<int32_t>(seeds));
          }
        }
      }
      if (a.has("surfaces")) {
        spec->clear_surfaces();
        for (const std::string& s : Split(a.str("surfaces"), ',')) {
          spec->add_surfaces(Name("surfaces", s));
        }
      }
      if (a.has("env-steps") && a.has("train-time")) {
        throw Usage{"give one budget: --env-steps or --train-time"};
      }
      if (auto v = a.int64("env-steps")) spec->set_train_env_steps(*v);
      if (a.has("train-time")) {
        spec->set_train_time_s(
            static_cast<double>(DurationSeconds("train-time", a.str("train-time"))));
      }
      if (auto v = a.int32("eval-laps")) spec->set_eval_laps(*v);
      if (auto v = a.real("eval-randomisation")) spec->set_eval_randomisation(*v);
      if (auto v = a.int32("parallel")) spec->set_max_parallel_jobs(*v);
      if (auto v = a.int32("checkpoint-every")) spec->set_checkpoint_every(*v);
      if (a.on("overlap")) spec->set_overlap(true);
      if (a.has("name")) study->set_display_name(a.str("name"));
      if (a.has("experiment")) study->set_experiment(Name("experiments", a.str("experiment")));
      if (a.has("request-id")) r.set_request_id(a.str("request-id"));
      const bool detach = a.on("detach");
      a.Done();
      pb::Study created;
      if (int rc = Call([&](auto* c, auto& q, auto* o) { return studies_->CreateStudy(c, q, o); },
                        r, &created)) {
        return rc;
      }
      if (detach) {
        std::cout << (json_ ? Json(created) : created.name()) << "\n";
        return 0;
      }
      if (!json_) {
        std::cerr << created.name() << ": " << created.cells_size() << " cells (driftctl study "
                  << "watch " << created.name() << " follows it again; the study goes on "
                  << "without this command)\n";
      }
      return WatchStudy(created.name());
    }
    if (sub == "list") {
      a.Done();
      if (!a.positional().empty()) throw Usage{"study list takes no arguments"};
      pb::ListStudiesRequest r;
      do {
        pb::ListStudiesResponse resp;
        if (int rc = Call([&](auto* c, auto& q, auto* o) { return studies_->ListStudies(c, q, o); },
                          r, &resp)) {
          return rc;
        }
        for (const pb::Study& st : resp.studies()) ShowStudy(st, false);
        r.set_page_token(resp.next_page_token());
      } while (!r.page_token().empty());
      return 0;
    }
    if (sub != "show" && sub != "watch" && sub != "cancel" && sub != "resume" &&
        sub != "reevaluate" && sub != "report") {
      throw Usage{subs};
    }
    const std::string out_dir = sub == "report" ? a.str("out") : "";
    pb::ReevaluateStudyRequest reevaluate;
    if (sub == "reevaluate") {
      if (a.has("methods")) {
        for (const std::string& m : Split(a.str("methods"), ',')) reevaluate.add_methods(m);
      }
      if (auto v = a.real("eval-randomisation")) reevaluate.set_eval_randomisation(*v);
      if (auto v = a.int32("eval-laps")) reevaluate.set_eval_laps(*v);
    }
    a.Done();
    if (a.positional().size() != 1) {
      throw Usage{"study " + sub + " needs one study (3 or studies/3)"};
    }
    const std::string name = Name("studies", a.positional()[0]);
    pb::Study st;
    if (sub == "show") {
      if (int rc = GetStudyOnce(name, &st)) return rc;
      ShowStudy(st, true);
      return 0;
    }
    if (sub == "watch") return WatchStudy(name);
    if (sub == "cancel") {
      pb::CancelStudyRequest r;
      r.set_name(name);
      if (int rc = Call([&](auto* c, auto& q, auto* o) { return studies_->CancelStudy(c, q, o); },
                        r, &st)) {
        return rc;
      }
      ShowStudy(st, false);
      return 0;
    }
    if (sub == "reevaluate") {
      reevaluate.set_name(name);
      if (int rc =
              Call([&](auto* c, auto& q, auto* o) { return studies_->ReevaluateStudy(c, q, o); },
                   reevaluate, &st)) {
        return rc;
      }
      ShowStudy(st, false);
      return 0;
    }
    if (sub == "resume") {
      pb::ResumeStudyRequest r;
      r.set_name(name);
      if (int rc = Call([&](auto* c, auto& q, auto* o) { return studies_->ResumeStudy(c, q, o); },
                        r, &st)) {
        return rc;
      }
      ShowStudy(st, false);
      return 0;
    }
    return Report(name, out_dir);
  }

  // `study report`: /usr/bin/python3 -m driftlab.report, with this command's connection in its
  // environment (the Python client reads DRIFTLAB_SERVER, DRIFTLAB_CA, ... as driftctl does).
  int Report(const std::string& name, const std::string& out_dir) {
    setenv("DRIFTLAB_SERVER", target_.c_str(), 1);
    if (flags_.ca_file) setenv("DRIFTLAB_CA", flags_.ca_file->c_str(), 1);
    if (flags_.tls) setenv("DRIFTLAB_TLS", "1", 1);
    if (flags_.client_cert_file)
      setenv("DRIFTLAB_CLIENT_CERT", flags_.client_cert_file->c_str(), 1);
    if (flags_.client_key_file) setenv("DRIFTLAB_CLIENT_KEY", flags_.client_key_file->c_str(), 1);
    if (flags_.server_name) setenv("DRIFTLAB_TLS_SERVER_NAME", flags_.server_name->c_str(), 1);
    if (flags_.token_file) setenv("DRIFTLAB_TOKEN_FILE", flags_.token_file->c_str(), 1);
    // The package: $DRIFTLAB_PYTHONPATH, this build's source tree, or the installed one.
    std::string path = std::getenv("DRIFTLAB_PYTHONPATH") ? std::getenv("DRIFTLAB_PYTHONPATH") : "";
#ifdef DRIFTCTL_SOURCE_PYTHON_DIR
    if (path.empty() && access(DRIFTCTL_SOURCE_PYTHON_DIR "/driftlab/report.py", R_OK) == 0) {
      path = DRIFTCTL_SOURCE_PYTHON_DIR;
      if (!std::getenv("DRIFTLAB_PY_STUBS"))
        setenv("DRIFTLAB_PY_STUBS", DRIFTCTL_BUILD_PYTHON_DIR, 1);
    }
#endif
    if (!path.empty()) {
      const char* old = std::getenv("PYTHONPATH");
      const std::string joined = old && *old ? path + ":" + old : path;
      setenv("PYTHONPATH", joined.c_str(), 1);
    }
    const std::string out = out_dir.empty() ? "study-" + name.substr(name.find('/') + 1) : out_dir;
    std::vector<std::string> args = {
        "/usr/bin/python3", "-m", "driftlab.report", name, "--out", out};
    std::vector<char*> argv;
    for (std::string& s : args) argv.push_back(s.data());
    argv.push_back(nullptr);
    std::cout.flush();
    execv(argv[0], argv.data());
    std::cerr << "driftctl: cannot run /usr/bin/python3 for the report: " << std::strerror(errno)
              << " (install python3, python3-matplotlib and the driftlab Python client)\n";
    return 2;
  }

  bool json_;
  std::string target_;
  driftctl::Connection connection_;
  driftctl::ConnectionFlags flags_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<pb::JobService::Stub> jobs_;
  std::unique_ptr<pb::RunService::Stub> runs_;
  std::unique_ptr<pb::LapService::Stub> laps_;
  std::unique_ptr<pb::SessionService::Stub> sessions_;
  std::unique_ptr<pb::TrackService::Stub> tracks_;
  std::unique_ptr<pb::PlanService::Stub> plans_;
  std::unique_ptr<pb::SurfaceService::Stub> surfaces_;
  std::unique_ptr<pb::InfoService::Stub> info_;
  std::unique_ptr<pb::StudyService::Stub> studies_;
};

}  // namespace

int main(int argc, char** argv) {
  tzset();
  // gRPC's own log lines (a failed TLS handshake logs one) repeat what driftctl says about the
  // failure; GRPC_VERBOSITY=ERROR (or DEBUG) brings them back.
  if (std::getenv("GRPC_VERBOSITY") == nullptr) gpr_set_log_function([](gpr_log_func_args*) {});
  std::vector<std::string> args(argv + 1, argv + argc);
  bool json = false;
  driftctl::ConnectionFlags flags;
  // The connection flags that take a value, by name.
  const std::map<std::string, std::optional<std::string>*> valued = {
      {"server", &flags.server},
      {"ca", &flags.ca_file},
      {"client-cert", &flags.client_cert_file},
      {"client-key", &flags.client_key_file},
      {"tls-server-name", &flags.server_name},
      {"token-file", &flags.token_file}};
  // --json and the connection flags may come before or after the command.
  std::vector<std::string> rest;
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const std::string name = a.rfind("--", 0) == 0 ? a.substr(2, a.find('=') - 2) : "";
    const auto flag = valued.find(name);
    if (a == "--json") {
      json = true;
    } else if (a == "--tls") {
      flags.tls = true;
    } else if (name == "token") {
      std::cerr << "driftctl: there is no --token flag (a command line shows in ps): put the "
                   "token in DRIFTLAB_TOKEN, or in a file for --token-file FILE\n";
      return 2;
    } else if (flag != valued.end()) {
      if (a.find('=') != std::string::npos) {
        *flag->second = a.substr(a.find('=') + 1);
      } else if (i + 1 < args.size()) {
        *flag->second = args[++i];
      } else {
        std::cerr << "driftctl: " << a << " needs a value\n" << kUsage;
        return 2;
      }
    } else if (rest.empty() && (a == "--help" || a == "-h" || a == "help")) {
      std::cout << kUsage;
      return 0;
    } else {
      rest.push_back(a);
    }
  }
  if (rest.empty()) {
    std::cerr << kUsage;
    return 2;
  }
  const std::string cmd = rest[0];
  rest.erase(rest.begin());
  // `driftctl train --help` (or -h) anywhere after the command: the usage, not "needs a value".
  for (const std::string& a : rest) {
    if (a == "--help" || a == "-h") {
      std::cout << kUsage;
      return 0;
    }
  }
  driftctl::Connection connection;
  std::string error;
  if (!driftctl::ResolveConnection(flags, std::getenv, &connection, &error)) {
    std::cerr << "driftctl: " << error << "\n";
    return 2;
  }
  for (const std::string& w : connection.warnings) std::cerr << "driftctl: warning: " << w << "\n";
  try {
    return Cli(connection, flags, json).Run(cmd, rest);
  } catch (const Usage& u) {
    std::cerr << "driftctl " << cmd << ": " << u.message << "\n" << kUsage;
    return 2;
  }
}
