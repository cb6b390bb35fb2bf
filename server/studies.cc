#include "server/studies.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <set>

#include "server/api.h"
#include "server/services.h"
#include "trainer/checkpoint.h"

namespace driftlab {

const char* const kStudyMethods[11] = {
    "plan",     "mlt-tgrl", "mlt-tgrl-tuned",         "mlt-rl",          "cl-tgrl",
    "cl-rl",    "cai2020",  "mlt-tgrl-no-end-reward", "mlt-tgrl-no-aas", "nmpc",
    "classical"};

namespace {

constexpr int kMaxCells = 4096;
constexpr int64_t kMaxLaps = 100000;  // Evaluation laps of a whole study.
// A train cell fails after this many train jobs in a row that ended interrupted without a newer
// checkpoint (a server restart that interrupts a cell which checkpoints costs nothing).
constexpr int kMaxStalledTrainJobs = 3;
constexpr int kMaxTrainJobs = 100;   // And after this many train jobs in all.
constexpr int kMaxEvaluateJobs = 3;  // Evaluations of a cell, a reference's plan jobs.
// The evaluation laps' plant randomisation CreateStudy stores when the spec gives none.
constexpr double kDefaultEvalRandomisation = 0.1;
// Passes (about a second each) a cell's job may be refused with FAILED_PRECONDITION or INTERNAL
// (a run still being marked ended, a busy store) before the cell fails.
constexpr int kMaxRefusedPasses = 60;

struct MethodInfo {
  pb::Preset preset = pb::PRESET_UNSPECIFIED;  // Training methods.
  bool needs_plan = false;
};

std::optional<MethodInfo> Method(const std::string& name) {
  static const std::map<std::string, MethodInfo>* m = new std::map<std::string, MethodInfo>{
      {"plan", {pb::PRESET_UNSPECIFIED, true}},
      {"mlt-tgrl", {pb::PRESET_MLT_TGRL, true}},
      {"mlt-tgrl-tuned", {pb::PRESET_MLT_TGRL_TUNED, true}},
      {"mlt-rl", {pb::PRESET_MLT_RL, true}},
      {"cl-tgrl", {pb::PRESET_CL_TGRL, false}},
      {"cl-rl", {pb::PRESET_CL_RL, false}},
      {"cai2020", {pb::PRESET_CAI2020, false}},
      {"mlt-tgrl-no-end-reward", {pb::PRESET_MLT_TGRL_NO_END_REWARD, true}},
      {"mlt-tgrl-no-aas", {pb::PRESET_MLT_TGRL_NO_AAS, true}},
      {"nmpc", {pb::PRESET_UNSPECIFIED, true}},
      {"classical", {pb::PRESET_UNSPECIFIED, false}}};
  auto it = m->find(name);
  if (it == m->end()) return std::nullopt;
  return it->second;
}

bool Trains(const std::string& method) {
  std::optional<MethodInfo> m = Method(method);
  return m && m->preset != pb::PRESET_UNSPECIFIED;
}

grpc::Status Invalid(const std::string& field, const std::string& message) {
  return ToGrpc(Status::InvalidArgument(field + ": " + message).WithField(field));
}

std::string SurfaceName(const std::string& given) {
  if (given.empty()) return "surfaces/tarmac";
  return given.find('/') == std::string::npos ? "surfaces/" + given : given;
}

bool Ended(pb::JobState s) {
  return s == pb::JOB_STATE_SUCCEEDED || s == pb::JOB_STATE_FAILED ||
         s == pb::JOB_STATE_CANCELLED || s == pb::JOB_STATE_INTERRUPTED;
}

bool CellEnded(pb::StudyCellState s) {
  return s == pb::STUDY_CELL_STATE_SUCCEEDED || s == pb::STUDY_CELL_STATE_FAILED ||
         s == pb::STUDY_CELL_STATE_CANCELLED;
}

void SetError(google::rpc::Status* out, int code, const std::string& message) {
  out->set_code(code);
  out->set_message(message);
}

// The error a job ended with, for a cell's or a reference's error.
void JobError(const pb::Job& job, const std::string& what, google::rpc::Status* out) {
  std::string message = job.name() + " (" + what + ") ";
  switch (job.state()) {
    case pb::JOB_STATE_CANCELLED:
      message += "was cancelled";
      break;
    case pb::JOB_STATE_INTERRUPTED:
      message += "was interrupted";
      break;
    default:
      message += "failed";
  }
  if (job.has_error() && !job.error().message().empty()) message += ": " + job.error().message();
  SetError(
      out,
      job.has_error() && job.error().code() != 0 ? job.error().code() : grpc::StatusCode::ABORTED,
      message);
}

std::string Key(const std::string& track, const std::string& surface) {
  return track + "\n" + surface;
}

// What a repeated CreateStudy with `given` must find stored: the same spec, except for the
// evaluation settings the request leaves unset (the stored study has CreateStudy's default, or
// what ReevaluateStudy set, or none when it was stored before the field existed).
bool SameStudySpec(pb::StudySpec stored, pb::StudySpec given) {
  if (!given.has_eval_randomisation()) stored.clear_eval_randomisation();
  if (!given.has_eval_laps()) stored.clear_eval_laps();
  return stored.SerializeAsString() == given.SerializeAsString();
}

grpc::Status CheckEvalRandomisation(const std::string& field, double f) {
  if (!(f >= 0.0 && f <= 0.5)) {
    return Invalid(field, FormatNumber(f) + " is out of range; give [0, 0.5]");
  }
  return grpc::Status::OK;
}

}  // namespace

grpc::Status ValidateStudySpec(const pb::StudySpec& spec, std::vector<pb::StudyCell>* cells,
                               std::vector<pb::StudyReference>* references) {
  const std::string f = "study.spec.";
  if (spec.methods().empty() || spec.methods_size() > 16) {
    return Invalid(f + "methods",
                   "give 1 to 16 methods (" + std::to_string(spec.methods_size()) +
                       " given) among plan, mlt-tgrl, mlt-tgrl-tuned, mlt-rl, cl-tgrl, "
                       "cl-rl, "
                       "cai2020, mlt-tgrl-no-end-reward, mlt-tgrl-no-aas, nmpc, "
                       "classical");
  }
  std::set<std::string> seen;
  bool any_training = false;
  for (int i = 0; i < spec.methods_size(); ++i) {
    const std::string field = f + "methods[" + std::to_string(i) + "]";
    const std::string& m = spec.methods(i);
    if (!Method(m)) {
      return Invalid(field,
                     QuoteInput(m, 64) +
                         " is not a method; give plan, mlt-tgrl, mlt-tgrl-tuned, mlt-rl, cl-tgrl, "
                         "cl-rl, "
                         "cai2020, mlt-tgrl-no-end-reward, mlt-tgrl-no-aas, nmpc or "
                         "classical");
    }
    if (!seen.insert(m).second) return Invalid(field, QuoteInput(m) + " is given twice");
    any_training = any_training || Trains(m);
  }
  if (spec.tracks().empty() || spec.tracks_size() > 16) {
    return Invalid(f + "tracks",
                   "give 1 to 16 tracks (" + std::to_string(spec.tracks_size()) + " given)");
  }
  std::vector<std::string> labels;
  for (int i = 0; i < spec.tracks_size(); ++i) {
    const std::string field = f + "tracks[" + std::to_string(i) + "]";
    StatusOr<TrackInput> track = TrackFrom(spec.tracks(i).track(), field + ".track");
    if (!track.ok()) {  // NOT_FOUND for an unknown name, as CreateJob answers it.
      const Status& e = track.status();
      return ToGrpc(Status(e.code(), field + ".track: " + e.message()).WithField(field + ".track"));
    }
    if (std::find(labels.begin(), labels.end(), track->label) != labels.end()) {
      return Invalid(field + ".track", QuoteInput(track->label) + " is given twice");
    }
    labels.push_back(track->label);
    if (spec.tracks(i).has_seeds() &&
        (spec.tracks(i).seeds() < 1 || spec.tracks(i).seeds() > 100)) {
      return Invalid(field + ".seeds",
                     std::to_string(spec.tracks(i).seeds()) + " is out of range; give [1, 100]");
    }
  }
  if (spec.surfaces_size() > 8) {
    return Invalid(f + "surfaces",
                   "give at most 8 surfaces (" + std::to_string(spec.surfaces_size()) + " given)");
  }
  std::vector<std::string> surfaces;
  for (int i = 0; i < spec.surfaces_size(); ++i) {
    const std::string field = f + "surfaces[" + std::to_string(i) + "]";
    const std::string name = SurfaceName(spec.surfaces(i));
    StatusOr<Surface> s = SurfaceFrom(name, field, Surface());
    if (!s.ok()) return ToGrpc(s.status(), field);
    if (std::find(surfaces.begin(), surfaces.end(), name) != surfaces.end()) {
      return Invalid(field, QuoteInput(spec.surfaces(i)) + " is given twice");
    }
    surfaces.push_back(name);
  }
  if (surfaces.empty()) surfaces.push_back("surfaces/tarmac");
  switch (spec.budget_case()) {
    case pb::StudySpec::kTrainEnvSteps:
      if (spec.train_env_steps() < 1 || spec.train_env_steps() > 10000000000LL) {
        return Invalid(f + "train_env_steps", std::to_string(spec.train_env_steps()) +
                                                  " is out of range; give [1, 10000000000]");
      }
      break;
    case pb::StudySpec::kTrainTimeS:
      if (!(spec.train_time_s() > 0 && spec.train_time_s() <= 31536000)) {
        return Invalid(f + "train_time_s", FormatNumber(spec.train_time_s()) +
                                               " s is out of range; give (0, 31536000]");
      }
      break;
    default:
      if (any_training) {
        return Invalid(f + "train_env_steps",
                       "a study with a training method needs a budget: train_env_steps or "
                       "train_time_s, the same for every method");
      }
  }
  if (spec.has_eval_laps() && (spec.eval_laps() < 1 || spec.eval_laps() > 1000)) {
    return Invalid(f + "eval_laps",
                   std::to_string(spec.eval_laps()) + " is out of range; give [1, 1000]");
  }
  if (spec.has_max_parallel_jobs() &&
      (spec.max_parallel_jobs() < 1 || spec.max_parallel_jobs() > 1024)) {
    return Invalid(f + "max_parallel_jobs",
                   std::to_string(spec.max_parallel_jobs()) + " is out of range; give [1, 1024]");
  }
  if (spec.has_checkpoint_every() &&
      (spec.checkpoint_every() < 1 || spec.checkpoint_every() > 10000000)) {
    return Invalid(f + "checkpoint_every", std::to_string(spec.checkpoint_every()) +
                                               " is out of range; give [1, 10000000]");
  }
  if (spec.has_eval_randomisation()) {
    if (grpc::Status s =
            CheckEvalRandomisation(f + "eval_randomisation", spec.eval_randomisation());
        !s.ok()) {
      return s;
    }
  }
  std::vector<pb::StudyCell> out;
  std::vector<pb::StudyReference> refs;
  for (int t = 0; t < spec.tracks_size(); ++t) {
    const int seeds = spec.tracks(t).has_seeds() ? spec.tracks(t).seeds() : 1;
    for (const std::string& surface : surfaces) {
      bool needs_plan = false;
      for (int k = 1; k <= seeds; ++k) {
        for (const std::string& m : spec.methods()) {
          if (!Trains(m) && k > 1) continue;  // Deterministic: one cell.
          needs_plan = needs_plan || Method(m)->needs_plan;
          pb::StudyCell c;
          c.set_method(m);
          c.set_track(labels[t]);
          c.set_surface(surface);
          c.set_seed(Trains(m) ? k : 0);
          c.set_state(pb::STUDY_CELL_STATE_PENDING);
          out.push_back(std::move(c));
        }
      }
      if (needs_plan) {
        pb::StudyReference r;
        r.set_track(labels[t]);
        r.set_surface(surface);
        refs.push_back(std::move(r));
      }
    }
  }
  if (out.size() > kMaxCells) {
    return Invalid(f + "methods", std::to_string(out.size()) + " cells; the limit is " +
                                      std::to_string(kMaxCells));
  }
  const int64_t laps =
      static_cast<int64_t>(out.size()) * (spec.has_eval_laps() ? spec.eval_laps() : 10);
  if (laps > kMaxLaps) {
    return Invalid(f + "eval_laps", std::to_string(laps) + " evaluation laps in all (" +
                                        std::to_string(out.size()) + " cells); the limit is " +
                                        std::to_string(kMaxLaps));
  }
  if (cells) *cells = std::move(out);
  if (references) *references = std::move(refs);
  return grpc::Status::OK;
}

StudyManager::StudyManager(ServiceEnv* env) : env_(env) {}

StudyManager::~StudyManager() { Stop(); }

void StudyManager::IndexTracks(Active& a) {
  a.track_index.clear();
  for (int t = 0; t < a.study.spec().tracks_size(); ++t) {
    // The label as validation made it; cells carry it.
    StatusOr<TrackInput> track = TrackFrom(a.study.spec().tracks(t).track(), "track");
    if (track.ok()) a.track_index[track->label] = t;
  }
}

grpc::Status StudyManager::Start() {
  StatusOr<std::vector<StudyRecord>> rows = env_->store->ListStudies(0, 1 << 20, true);
  if (!rows.ok()) return ToGrpc(rows.status());
  {
    std::lock_guard<std::mutex> lock(mu_);
    for (const StudyRecord& r : *rows) {
      Active a;
      if (!a.study.ParseFromString(r.body)) continue;
      // A crash between its first two writes left it without these.
      if (a.study.name().empty()) a.study.set_name("studies/" + std::to_string(r.id));
      if (a.study.experiment().empty()) {
        a.study.set_experiment("experiments/study-" + std::to_string(r.id));
      }
      a.study.set_cells_total(a.study.cells_size());  // Stored before cells_total.
      a.principal.name = r.principal;
      a.principal.scope = Scope::kRun;
      IndexTracks(a);
      active_[r.id] = std::move(a);
    }
    started_ = true;
  }
  thread_ = std::thread([this] { Loop(); });
  return grpc::Status::OK;
}

void StudyManager::Stop() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void StudyManager::Loop() {
  std::unique_lock<std::mutex> lock(mu_);
  while (!stop_) {
    lock.unlock();
    AdvanceAll();
    lock.lock();
    cv_.wait_for(lock, std::chrono::seconds(1), [this] { return stop_; });
  }
}

void StudyManager::AdvanceAll() {
  std::lock_guard<std::mutex> lock(mu_);
  if (stop_ || env_->draining.load()) return;
  for (auto it = active_.begin(); it != active_.end();) {
    const bool changed = Advance(it->first, it->second);
    const bool running = it->second.study.state() == pb::STUDY_STATE_RUNNING;
    if (changed) (void)Save(it->first, it->second.study, running);
    it = running ? std::next(it) : active_.erase(it);
  }
}

grpc::Status StudyManager::Save(int64_t id, const pb::Study& study, bool active) {
  StudyRecord r;
  r.id = id;
  r.active = active;
  r.updated_unix_s = UnixNow();
  pb::Study stored = study;
  SetTimestamp(r.updated_unix_s, stored.mutable_update_time());
  for (pb::StudyCell& c : *stored.mutable_cells()) c.set_progress(0);  // Live only.
  r.body = stored.SerializeAsString();
  return ToGrpc(env_->store->UpdateStudy(r));
}

namespace {

// The job a cell or reference made last; false when it cannot be read now.
bool LastJob(ServiceEnv* env, const std::string& name, pb::Job* out) {
  StatusOr<int64_t> id = ParseId(name, "jobs", "job");
  if (!id.ok()) return false;
  std::optional<JobRecord> live = env->runner->GetLive(*id);
  if (live) {
    ToProto(*live, out);
    return true;
  }
  StatusOr<JobRecord> job = env->runner->Get(*id);
  if (!job.ok()) return false;
  ToProto(*job, out);
  return true;
}

// Whether CreateJob's refusal is for now only (a full queue, a draining server).
bool Later(const grpc::Status& s) {
  return s.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED ||
         s.error_code() == grpc::StatusCode::UNAVAILABLE;
}

// Refusals that usually pass within seconds (a run still being marked ended, a busy store):
// tried again on later passes, up to kMaxRefusedPasses.
bool Transient(const grpc::Status& s) {
  return s.error_code() == grpc::StatusCode::FAILED_PRECONDITION ||
         s.error_code() == grpc::StatusCode::INTERNAL;
}

// A train cell's env steps and training time from its run's latest checkpoint (the run's
// totals, as the budget counts them); whether they spend the study's budget. Unchanged when the
// run has no readable checkpoint.
bool SyncTraining(Store* store, const pb::StudySpec& spec, pb::StudyCell* c) {
  StatusOr<int64_t> run = ParseId(c->train_run(), "runs", "run");
  if (!run.ok()) return false;
  StatusOr<CheckpointRecord> checkpoint = store->LatestCheckpoint(*run);
  if (!checkpoint.ok()) return false;
  StatusOr<CheckpointCounters> counters = ReadCheckpointCounters(checkpoint->path);
  if (!counters.ok()) return false;
  c->set_env_steps(counters->env_steps);
  c->set_train_time_s(counters->train_time_s);
  if (spec.budget_case() == pb::StudySpec::kTrainEnvSteps) {
    return counters->env_steps >= spec.train_env_steps();
  }
  return spec.budget_case() == pb::StudySpec::kTrainTimeS &&
         counters->train_time_s >= spec.train_time_s();
}

// The cell's evaluate jobs since its last succeeded one (a re-evaluation counts anew).
int EvaluationsSinceLastSuccess(ServiceEnv* env, const pb::StudyCell& c) {
  int evaluations = 0;
  for (int i = c.jobs_size() - 1; i >= 0; --i) {
    pb::Job job;
    if (!LastJob(env, c.jobs(i), &job) || job.kind() != pb::JOB_KIND_EVALUATE) continue;
    if (job.state() == pb::JOB_STATE_SUCCEEDED) break;
    ++evaluations;
  }
  return evaluations;
}

// The cell's last train jobs in a row that ended interrupted without a newer checkpoint.
int StalledTrainJobs(ServiceEnv* env, const pb::StudyCell& c) {
  std::vector<std::pair<pb::JobState, int>> train;  // State, checkpoint episode.
  for (const std::string& name : c.jobs()) {
    pb::Job job;
    if (!LastJob(env, name, &job) || job.kind() != pb::JOB_KIND_TRAIN) continue;
    train.emplace_back(job.state(), job.train_result().checkpoint_episode());
  }
  int stalled = 0;
  for (int i = static_cast<int>(train.size()) - 1; i >= 0; --i) {
    const int before = i > 0 ? train[i - 1].second : 0;
    if (train[i].first != pb::JOB_STATE_INTERRUPTED || train[i].second > before) break;
    ++stalled;
  }
  return stalled;
}

}  // namespace

bool StudyManager::Advance(int64_t id, Active& a) {
  pb::Study& study = a.study;
  const pb::StudySpec& spec = study.spec();
  const int parallel =
      spec.has_max_parallel_jobs() ? spec.max_parallel_jobs() : env_->runner->workers();
  const std::string prefix = "studies/" + std::to_string(id);
  bool changed = false;
  bool blocked = false;  // CreateJob refused for now: make no more jobs this pass.
  int running = 0;

  std::map<std::string, int> ref_index;
  for (int r = 0; r < study.references_size(); ++r) {
    ref_index[Key(study.references(r).track(), study.references(r).surface())] = r;
  }

  auto submit = [&](const std::string& request_id, const pb::JobSpec& job_spec,
                    pb::Job* job) -> grpc::Status {
    pb::CreateJobRequest req;
    req.mutable_job()->set_experiment(study.experiment());
    req.mutable_job()->set_request_id(request_id);
    *req.mutable_job()->mutable_spec() = job_spec;
    grpc::Status s = CreateJobAs(env_, req, a.principal, job);
    if (Later(s)) blocked = true;
    return s;
  };

  // References: their plan jobs.
  for (int r = 0; r < study.references_size(); ++r) {
    pb::StudyReference& ref = *study.mutable_references(r);
    if (ref.job().empty() || !ref.plan().empty() || ref.has_error()) continue;
    pb::Job job;
    if (!LastJob(env_, ref.job(), &job)) continue;
    if (!Ended(job.state())) {
      ++running;
      continue;
    }
    changed = true;
    if (job.state() == pb::JOB_STATE_SUCCEEDED) {
      ref.set_plan(job.plan_result().plan());
    } else if (job.state() == pb::JOB_STATE_INTERRUPTED && ref.attempts() < kMaxEvaluateJobs) {
      ref.clear_job();  // Planned again below.
    } else {
      JobError(job, "the plan of " + ref.track() + " on " + ref.surface(), ref.mutable_error());
    }
  }
  for (const pb::StudyCell& c : study.cells()) {
    if ((c.state() == pb::STUDY_CELL_STATE_TRAINING ||
         c.state() == pb::STUDY_CELL_STATE_EVALUATING) &&
        c.jobs_size() > 0) {
      pb::Job job;
      if (LastJob(env_, c.jobs(c.jobs_size() - 1), &job) && !Ended(job.state())) ++running;
    }
  }

  const int laps = spec.has_eval_laps() ? spec.eval_laps() : 10;
  // The cells that train nothing first (plans, the model-based methods: minutes, not hours), so
  // that a partial study has them for every track; then the training cells in their order.
  std::vector<int> order;
  for (int pass = 0; pass < 2; ++pass) {
    for (int i = 0; i < study.cells_size(); ++i) {
      if (Trains(study.cells(i).method()) == (pass == 1)) order.push_back(i);
    }
  }
  for (const int i : order) {
    pb::StudyCell& c = *study.mutable_cells(i);
    if (CellEnded(c.state())) continue;
    const std::optional<MethodInfo> method = Method(c.method());
    const auto t = a.track_index.find(c.track());
    if (!method || t == a.track_index.end()) {  // A store written by another build.
      c.set_state(pb::STUDY_CELL_STATE_FAILED);
      SetError(c.mutable_error(), grpc::StatusCode::FAILED_PRECONDITION,
               !method ? "'" + c.method() + "' is not a method of this server"
                       : "the track '" + c.track() + "' no longer loads");
      changed = true;
      continue;
    }
    const pb::TrackSource& track = spec.tracks(t->second).track();
    const std::string cell_prefix = prefix + "/cells/" + std::to_string(i) + "/";

    if (c.state() == pb::STUDY_CELL_STATE_TRAINING ||
        c.state() == pb::STUDY_CELL_STATE_EVALUATING) {
      pb::Job job;
      if (c.jobs().empty() || !LastJob(env_, c.jobs(c.jobs_size() - 1), &job)) continue;
      if (!Ended(job.state())) continue;
      changed = true;
      if (c.state() == pb::STUDY_CELL_STATE_TRAINING) {
        const bool spent = SyncTraining(env_->store, spec, &c);
        if (spent || job.state() == pb::JOB_STATE_SUCCEEDED) {
          c.set_trained(true);
          c.set_state(pb::STUDY_CELL_STATE_PENDING);  // Evaluated next.
        } else if (job.state() == pb::JOB_STATE_INTERRUPTED && c.train_attempts() < kMaxTrainJobs &&
                   StalledTrainJobs(env_, c) < kMaxStalledTrainJobs) {
          c.set_state(pb::STUDY_CELL_STATE_PENDING);  // Resumed next.
        } else {
          c.set_state(pb::STUDY_CELL_STATE_FAILED);
          JobError(job, "training", c.mutable_error());
          continue;
        }
      } else {
        if (job.state() == pb::JOB_STATE_SUCCEEDED) {
          c.set_state(pb::STUDY_CELL_STATE_SUCCEEDED);
          c.clear_laps();
          for (const std::string& lap : job.evaluate_result().laps()) c.add_laps(lap);
          *c.mutable_statistics() = job.evaluate_result().statistics();
          c.set_evaluate_run(job.run());
          continue;
        }
        if (job.state() == pb::JOB_STATE_INTERRUPTED &&
            EvaluationsSinceLastSuccess(env_, c) < kMaxEvaluateJobs) {
          c.set_state(pb::STUDY_CELL_STATE_PENDING);
        } else {
          c.set_state(pb::STUDY_CELL_STATE_FAILED);
          JobError(job, "evaluation", c.mutable_error());
          continue;
        }
      }
    }
    if (c.state() != pb::STUDY_CELL_STATE_PENDING) continue;

    // Its reference plan first.
    std::string plan;
    const pb::StudyReference* reference = nullptr;
    if (method->needs_plan) {
      const int r = ref_index[Key(c.track(), c.surface())];
      pb::StudyReference& ref = *study.mutable_references(r);
      reference = &ref;
      if (ref.has_error()) {
        c.set_state(pb::STUDY_CELL_STATE_FAILED);
        *c.mutable_error() = ref.error();
        changed = true;
        continue;
      }
      if (ref.plan().empty()) {
        if (ref.job().empty() && !blocked && running < parallel) {
          pb::JobSpec js;
          pb::PlanJobSpec* p = js.mutable_plan();
          *p->mutable_track() = track;
          p->set_surface(c.surface());
          p->set_ds_m(2.0);  // As the trainer plans a reference (workflows.h PlanForTracking).
          p->set_boundary_margin_m(0.5);
          pb::Job job;
          // One request id per plan job of this reference (an interrupted one is made again).
          const std::string rid =
              prefix + "/references/" + std::to_string(r) + "/" + std::to_string(ref.attempts());
          grpc::Status s = submit(rid, js, &job);
          if (s.ok()) {
            ref.set_job(job.name());
            ref.set_attempts(ref.attempts() + 1);
            ++running;
            changed = true;
          } else if (!Later(s)) {
            SetError(ref.mutable_error(), s.error_code(), "the plan job: " + s.error_message());
            changed = true;
          }
        }
        continue;
      }
      plan = ref.plan();
    }

    if (c.method() == "plan") {
      // The plan itself as a row: its lap.
      pb::Job job;
      if (!LastJob(env_, reference->job(), &job)) continue;
      c.set_plan(plan);
      c.set_evaluate_run(job.run());
      c.clear_jobs();
      c.add_jobs(reference->job());
      c.clear_laps();
      c.add_laps(job.plan_result().lap());
      StatusOr<int64_t> lap_id = ParseId(job.plan_result().lap(), "laps", "lap");
      StatusOr<LapRecord> lap =
          lap_id.ok() ? env_->store->GetLap(*lap_id) : StatusOr<LapRecord>(lap_id.status());
      if (lap.ok()) {
        ToProto(*lap, c.mutable_statistics());
        c.set_state(pb::STUDY_CELL_STATE_SUCCEEDED);
      } else {
        c.set_state(pb::STUDY_CELL_STATE_FAILED);
        SetError(c.mutable_error(), grpc::StatusCode::INTERNAL,
                 "the plan's lap: " + lap.status().message());
      }
      changed = true;
      continue;
    }
    if (blocked || running >= parallel) continue;

    if (method->preset != pb::PRESET_UNSPECIFIED && !c.trained() && !c.train_run().empty() &&
        SyncTraining(env_->store, spec, &c)) {
      c.set_trained(true);  // Its run spent the budget (a cancel that came too late, say).
      changed = true;
    }
    pb::JobSpec js;
    const bool train = method->preset != pb::PRESET_UNSPECIFIED && !c.trained();
    if (train) {
      pb::TrainJobSpec* t = js.mutable_train();
      bool resume = false;
      if (!c.train_run().empty()) {
        StatusOr<int64_t> run = ParseId(c.train_run(), "runs", "run");
        resume = run.ok() && env_->store->LatestCheckpoint(*run).ok();
      }
      if (resume) {
        t->set_resume_run(c.train_run());
      } else {
        t->set_preset(method->preset);
        *t->mutable_track() = track;
        t->set_reference_plan(plan);
        t->set_seed(c.seed());
        t->set_surface(c.surface());
        t->set_checkpoint_every(spec.has_checkpoint_every() ? spec.checkpoint_every() : 25);
        t->set_overlap(spec.overlap());
      }
      if (spec.budget_case() == pb::StudySpec::kTrainEnvSteps) {
        t->set_max_env_steps(spec.train_env_steps());
      } else {
        t->set_max_train_time_s(spec.train_time_s());
      }
    } else {
      pb::EvaluateJobSpec* e = js.mutable_evaluate();
      *e->mutable_track() = track;
      e->set_laps(laps);
      e->set_seed(1);
      e->set_surface(c.surface());
      e->set_randomisation(spec.eval_randomisation());  // Absent (an older study): 0.
      if (c.method() == "classical") {
        e->set_classical(true);
        e->set_centreline(true);
      } else if (c.method() == "nmpc") {
        e->set_nmpc(true);
        e->set_reference_plan(plan);
      } else {
        // The reference the policy trained with: the study's plan, or the centreline.
        e->set_policy_run(c.train_run());
        if (plan.empty()) {
          e->set_centreline(true);
        } else {
          e->set_reference_plan(plan);
        }
      }
    }
    pb::Job job;
    grpc::Status s = submit(cell_prefix + std::to_string(c.jobs_size()), js, &job);
    if (!s.ok() && Transient(s) && ++a.refusals[i] < kMaxRefusedPasses) continue;
    if (!s.ok()) {
      if (!Later(s)) {
        c.set_state(pb::STUDY_CELL_STATE_FAILED);
        SetError(c.mutable_error(), s.error_code(),
                 std::string(train ? "the train job: " : "the evaluate job: ") + s.error_message());
        changed = true;
      }
      continue;
    }
    a.refusals.erase(i);
    changed = true;
    ++running;
    c.add_jobs(job.name());
    c.clear_error();
    if (!plan.empty()) c.set_plan(plan);
    if (train) {
      c.set_train_attempts(c.train_attempts() + 1);
      c.set_train_run(job.run());
      c.set_state(pb::STUDY_CELL_STATE_TRAINING);
    } else {
      c.set_state(pb::STUDY_CELL_STATE_EVALUATING);
    }
  }

  int done = 0;
  for (const pb::StudyCell& c : study.cells()) done += CellEnded(c.state()) ? 1 : 0;
  if (done != study.cells_done()) {
    study.set_cells_done(done);
    changed = true;
  }
  if (done == study.cells_size() && study.state() == pb::STUDY_STATE_RUNNING) {
    study.set_state(pb::STUDY_STATE_SUCCEEDED);
    SetTimestamp(UnixNow(), study.mutable_end_time());
    changed = true;
  }
  return changed;
}

void StudyManager::Fill(pb::Study* study) {
  for (pb::StudyCell& c : *study->mutable_cells()) {
    if ((c.state() != pb::STUDY_CELL_STATE_TRAINING &&
         c.state() != pb::STUDY_CELL_STATE_EVALUATING) ||
        c.jobs().empty()) {
      continue;
    }
    StatusOr<int64_t> id = ParseId(c.jobs(c.jobs_size() - 1), "jobs", "job");
    if (!id.ok()) continue;
    std::optional<JobRecord> live = env_->runner->GetLive(*id);
    if (live) c.set_progress(live->progress);
  }
}

grpc::Status StudyManager::Create(const pb::CreateStudyRequest& req, const Principal& caller,
                                  pb::Study* out) {
  const pb::Study& given = req.study();
  if (given.display_name().size() > 128) {
    return Invalid("study.display_name", "is longer than 128 bytes");
  }
  if (req.request_id().size() > 128) {
    return Invalid("request_id", QuoteInput(req.request_id()) + " is longer than 128 bytes");
  }
  std::string experiment;
  if (!given.experiment().empty()) {
    StatusOr<std::string> e = ParseKey(given.experiment(), "experiments", "study.experiment");
    if (!e.ok()) return ToGrpc(e.status());
    experiment = given.experiment();
  }
  pb::StudySpec spec = given.spec();
  if (!spec.has_eval_randomisation()) spec.set_eval_randomisation(kDefaultEvalRandomisation);
  std::vector<pb::StudyCell> cells;
  std::vector<pb::StudyReference> refs;
  if (grpc::Status s = ValidateStudySpec(spec, &cells, &refs); !s.ok()) {
    return s;
  }
  std::lock_guard<std::mutex> lock(mu_);
  if (!started_ || stop_)
    return grpc::Status(grpc::StatusCode::UNAVAILABLE, "the server's studies are not running");
  if (!req.request_id().empty()) {
    StatusOr<std::optional<StudyRecord>> seen =
        env_->store->FindStudyByRequestId(caller.name, req.request_id());
    if (!seen.ok()) return ToGrpc(seen.status());
    if (*seen) {
      pb::Study before;
      before.ParseFromString((*seen)->body);
      if (!SameStudySpec(before.spec(), given.spec())) {
        return Invalid("request_id", QuoteInput(req.request_id()) +
                                         " was used for a study with another spec (" +
                                         before.name() + ")");
      }
      *out = before;
      auto it = active_.find((*seen)->id);
      if (it != active_.end()) *out = it->second.study;
      Fill(out);
      return grpc::Status::OK;
    }
  }
  pb::Study study;
  study.set_display_name(given.display_name());
  *study.mutable_spec() = spec;
  study.set_state(pb::STUDY_STATE_RUNNING);
  study.set_cells_total(static_cast<int32_t>(cells.size()));
  for (pb::StudyCell& c : cells) *study.add_cells() = std::move(c);
  for (pb::StudyReference& r : refs) *study.add_references() = std::move(r);
  study.set_principal(caller.name);
  const double now = UnixNow();
  SetTimestamp(now, study.mutable_create_time());
  StudyRecord row;
  row.principal = caller.name;
  row.request_id = req.request_id();
  row.active = true;
  row.created_unix_s = now;
  row.updated_unix_s = now;
  row.body = study.SerializeAsString();
  StatusOr<int64_t> id = env_->store->CreateStudy(row);
  if (!id.ok()) return ToGrpc(id.status());
  study.set_name("studies/" + std::to_string(*id));
  study.set_experiment(experiment.empty() ? "experiments/study-" + std::to_string(*id)
                                          : experiment);
  Active a;
  a.study = study;
  a.principal = caller;
  IndexTracks(a);
  if (grpc::Status s = Save(*id, study, true); !s.ok()) return s;
  active_[*id] = std::move(a);
  Advance(*id, active_[*id]);  // Its first jobs at once.
  (void)Save(*id, active_[*id].study, active_[*id].study.state() == pb::STUDY_STATE_RUNNING);
  *out = active_[*id].study;
  if (out->state() != pb::STUDY_STATE_RUNNING) active_.erase(*id);
  Fill(out);
  return grpc::Status::OK;
}

grpc::Status StudyManager::LoadStored(int64_t id, pb::Study* out) {
  StatusOr<StudyRecord> row = env_->store->GetStudy(id);
  if (!row.ok()) return ToGrpc(row.status());
  if (!out->ParseFromString(row->body)) {
    return grpc::Status(grpc::StatusCode::INTERNAL,
                        "studies/" + std::to_string(id) + ": its stored state does not parse");
  }
  out->set_cells_total(out->cells_size());  // Stored before cells_total.
  return grpc::Status::OK;
}

grpc::Status StudyManager::Get(int64_t id, pb::Study* out) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = active_.find(id);
    if (it != active_.end()) {
      *out = it->second.study;
      Fill(out);
      return grpc::Status::OK;
    }
  }
  return LoadStored(id, out);
}

grpc::Status StudyManager::List(const pb::ListStudiesRequest& req, pb::ListStudiesResponse* out) {
  StatusOr<int> size = PageSize(req.page_size(), 50);
  if (!size.ok()) return ToGrpc(size.status());
  int64_t before = 0;
  if (!req.page_token().empty()) {
    StatusOr<std::string> cursor = DecodePageToken(req.page_token(), "studies");
    if (!cursor.ok()) return ToGrpc(cursor.status());
    before = std::atoll(cursor->c_str());
  }
  StatusOr<std::vector<StudyRecord>> rows = env_->store->ListStudies(before, *size + 1, false);
  if (!rows.ok()) return ToGrpc(rows.status());
  for (int i = 0; i < static_cast<int>(rows->size()) && i < *size; ++i) {
    pb::Study* s = out->add_studies();
    if (grpc::Status g = Get((*rows)[i].id, s); !g.ok()) return g;
    s->clear_cells();
    s->clear_references();
    for (pb::StudyTrack& t : *s->mutable_spec()->mutable_tracks()) {
      if (t.track().has_csv()) t.mutable_track()->set_csv("");  // In GetStudy only.
    }
  }
  if (static_cast<int>(rows->size()) > *size) {
    out->set_next_page_token(EncodePageToken("studies", std::to_string((*rows)[*size - 1].id)));
  }
  return grpc::Status::OK;
}

grpc::Status StudyManager::Cancel(int64_t id, const Principal& caller, pb::Study* out) {
  std::lock_guard<std::mutex> lock(mu_);
  if (!started_ || stop_) {
    return grpc::Status(grpc::StatusCode::UNAVAILABLE, "the server's studies are not running");
  }
  auto it = active_.find(id);
  if (it == active_.end()) {
    StatusOr<StudyRecord> row = env_->store->GetStudy(id);
    if (!row.ok()) return ToGrpc(row.status());
    return grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                        "studies/" + std::to_string(id) + " is not running");
  }
  pb::Study& study = it->second.study;
  if (Status s = MayActOn(caller, study.principal(), study.name(), "cancelling"); !s.ok()) {
    return ToGrpc(s);
  }
  auto cancel = [&](const std::string& name) {
    StatusOr<int64_t> job = ParseId(name, "jobs", "job");
    if (job.ok()) (void)env_->runner->Cancel(*job);  // An ended job: nothing to do.
  };
  for (pb::StudyReference& r : *study.mutable_references()) {
    if (!r.job().empty() && r.plan().empty()) cancel(r.job());
  }
  for (pb::StudyCell& c : *study.mutable_cells()) {
    if (CellEnded(c.state())) continue;
    if (!c.jobs().empty()) cancel(c.jobs(c.jobs_size() - 1));
    c.set_state(pb::STUDY_CELL_STATE_CANCELLED);
  }
  // Time and env steps of a cancelled train job are picked up on resume (its last job ended).
  study.set_state(pb::STUDY_STATE_CANCELLED);
  SetTimestamp(UnixNow(), study.mutable_end_time());
  int done = 0;
  for (const pb::StudyCell& c : study.cells()) done += CellEnded(c.state()) ? 1 : 0;
  study.set_cells_done(done);
  if (grpc::Status s = Save(id, study, false); !s.ok()) return s;
  *out = study;
  active_.erase(it);
  return grpc::Status::OK;
}

grpc::Status StudyManager::Resume(int64_t id, const Principal& caller, pb::Study* out) {
  std::lock_guard<std::mutex> lock(mu_);
  if (!started_ || stop_) {
    return grpc::Status(grpc::StatusCode::UNAVAILABLE, "the server's studies are not running");
  }
  auto it = active_.find(id);
  if (it != active_.end()) {
    *out = it->second.study;
    Fill(out);
    return grpc::Status::OK;
  }
  Active a;
  if (grpc::Status s = LoadStored(id, &a.study); !s.ok()) return s;
  if (Status s = MayActOn(caller, a.study.principal(), a.study.name(), "resuming"); !s.ok()) {
    return ToGrpc(s);
  }
  bool unfinished = false;
  for (const pb::StudyCell& c : a.study.cells()) {
    unfinished = unfinished || c.state() != pb::STUDY_CELL_STATE_SUCCEEDED;
  }
  if (!unfinished || a.study.state() == pb::STUDY_STATE_RUNNING) {
    *out = a.study;  // Every cell succeeded: nothing runs again.
    return grpc::Status::OK;
  }
  return Restart(id, std::move(a), out, true);
}

grpc::Status StudyManager::Reevaluate(int64_t id, const pb::ReevaluateStudyRequest& req,
                                      const Principal& caller, pb::Study* out) {
  const bool new_settings = req.has_eval_randomisation() || req.has_eval_laps();
  if (req.has_eval_randomisation()) {
    if (grpc::Status s = CheckEvalRandomisation("eval_randomisation", req.eval_randomisation());
        !s.ok()) {
      return s;
    }
  }
  if (req.has_eval_laps() && (req.eval_laps() < 1 || req.eval_laps() > 1000)) {
    return Invalid("eval_laps",
                   std::to_string(req.eval_laps()) + " is out of range; give [1, 1000]");
  }
  if (new_settings && !req.methods().empty()) {
    return Invalid("methods",
                   "give no methods with new evaluation settings: every cell is then evaluated "
                   "under them, so that the study's spec says how all of its cells were");
  }
  std::lock_guard<std::mutex> lock(mu_);
  if (!started_ || stop_) {
    return grpc::Status(grpc::StatusCode::UNAVAILABLE, "the server's studies are not running");
  }
  Active a;
  if (grpc::Status s = LoadStored(id, &a.study); !s.ok()) return s;
  if (Status s = MayActOn(caller, a.study.principal(), a.study.name(), "re-evaluating"); !s.ok()) {
    return ToGrpc(s);
  }
  std::set<std::string> methods;
  for (int i = 0; i < req.methods_size(); ++i) {
    const std::string field = "methods[" + std::to_string(i) + "]";
    const std::string& m = req.methods(i);
    const auto& given = a.study.spec().methods();
    if (std::find(given.begin(), given.end(), m) == given.end()) {
      return Invalid(field, QuoteInput(m, 64) + " is not a method of " + a.study.name());
    }
    if (m == "plan") {
      return Invalid(field,
                     "'plan' is the study's reference plan (its row is the plan's own lap), not "
                     "an evaluation; a new plan is a new study");
    }
    methods.insert(m);
  }
  if (active_.count(id) != 0 || a.study.state() == pb::STUDY_STATE_RUNNING) {
    return grpc::Status(
        grpc::StatusCode::FAILED_PRECONDITION,
        a.study.name() + " is running; re-evaluate it when it has ended (or cancel it first)");
  }
  if (req.has_eval_laps()) {  // The study's bound on evaluation laps in all.
    const int64_t laps = static_cast<int64_t>(a.study.cells_size()) * req.eval_laps();
    if (laps > kMaxLaps) {
      return Invalid("eval_laps", std::to_string(laps) + " evaluation laps in all (" +
                                      std::to_string(a.study.cells_size()) +
                                      " cells); the limit is " + std::to_string(kMaxLaps));
    }
  }
  // Only the chosen succeeded cells run; a cell that failed or was cancelled stays as it is
  // (ResumeStudy runs those, training included).
  int chosen = 0;
  for (pb::StudyCell& c : *a.study.mutable_cells()) {
    if (c.method() == "plan" || c.state() != pb::STUDY_CELL_STATE_SUCCEEDED) continue;
    if (!methods.empty() && methods.count(c.method()) == 0) continue;
    c.set_state(pb::STUDY_CELL_STATE_PENDING);  // Evaluated again: its training is kept.
    if (Trains(c.method())) c.set_trained(true);
    c.clear_evaluate_run();
    c.clear_laps();
    c.clear_statistics();
    ++chosen;
  }
  if (chosen == 0) {
    return grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                        a.study.name() + " has no succeeded cell " +
                            (methods.empty() ? std::string("to evaluate again (the plan's row is "
                                                           "its own lap)")
                                             : "of the methods given to evaluate again"));
  }
  if (req.has_eval_randomisation()) {
    a.study.mutable_spec()->set_eval_randomisation(req.eval_randomisation());
  }
  if (req.has_eval_laps()) a.study.mutable_spec()->set_eval_laps(req.eval_laps());
  return Restart(id, std::move(a), out, false);
}

grpc::Status StudyManager::Restart(int64_t id, Active a, pb::Study* out, bool unfinished_too) {
  a.principal.name = a.study.principal();
  a.principal.scope = Scope::kRun;
  for (pb::StudyReference& r : *a.study.mutable_references()) {
    if (unfinished_too && r.plan().empty()) {  // Failed, or cancelled with the study: again.
      r.clear_error();
      r.clear_job();
    }
  }
  for (pb::StudyCell& c : *a.study.mutable_cells()) {
    if (c.state() == pb::STUDY_CELL_STATE_SUCCEEDED) continue;
    if (!unfinished_too && c.state() != pb::STUDY_CELL_STATE_PENDING) continue;
    if (!c.jobs().empty()) {
      // A job cancelled with the study must have stopped (a train job checkpoints first). Its
      // env steps and time are read from the checkpoint when the cell starts again.
      pb::Job job;
      if (LastJob(env_, c.jobs(c.jobs_size() - 1), &job) && !Ended(job.state())) {
        return grpc::Status(
            grpc::StatusCode::FAILED_PRECONDITION,
            a.study.name() + ": " + job.name() + " is still stopping; try again when it has ended");
      }
    }
    c.set_state(pb::STUDY_CELL_STATE_PENDING);
    c.clear_error();
  }
  a.study.set_state(pb::STUDY_STATE_RUNNING);
  a.study.clear_end_time();
  IndexTracks(a);
  if (grpc::Status s = Save(id, a.study, true); !s.ok()) return s;
  active_[id] = std::move(a);
  Advance(id, active_[id]);
  (void)Save(id, active_[id].study, active_[id].study.state() == pb::STUDY_STATE_RUNNING);
  *out = active_[id].study;
  if (out->state() != pb::STUDY_STATE_RUNNING) active_.erase(id);
  Fill(out);
  return grpc::Status::OK;
}

}  // namespace driftlab
