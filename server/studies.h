// Studies: methods x tracks x surfaces x seeds, each cell trained with one budget and evaluated
// with the same laps, run as ordinary jobs (docs/results.md). The manager is the only writer of
// a study's stored state; one thread advances every running study about once a second (and when
// woken): it plans each track and surface once, submits a cell's jobs as the study's principal,
// at most max_parallel_jobs at once, resumes a train cell whose job was interrupted from its
// run's latest checkpoint, and records each cell's statistics when its evaluation succeeds.
// A study survives a server restart: its jobs were interrupted and its cells continue.
//
// Internal to the gRPC layer (it includes the generated messages).
#ifndef DRIFTLAB_SERVER_STUDIES_H_
#define DRIFTLAB_SERVER_STUDIES_H_

#include <grpcpp/grpcpp.h>

#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "driftlab/v1/driftlab.pb.h"
#include "server/auth.h"

namespace driftlab {

namespace pb = ::driftlab::v1;
struct ServiceEnv;

// The study methods in the order a report lists them (StudySpec.methods).
extern const char* const kStudyMethods[11];

// INVALID_ARGUMENT naming the field path ("study.spec.methods[2]: ...") for a spec CreateStudy
// refuses; `cells` (when not null) gets the cells it expands to, in run order.
grpc::Status ValidateStudySpec(const pb::StudySpec& spec, std::vector<pb::StudyCell>* cells,
                               std::vector<pb::StudyReference>* references);

class StudyManager {
 public:
  explicit StudyManager(ServiceEnv* env);
  ~StudyManager();  // Stop().

  // Loads the running studies and starts advancing them. Call after the job runner started.
  grpc::Status Start();
  // Stops advancing (jobs already made go on); before the job runner shuts down.
  void Stop();

  grpc::Status Create(const pb::CreateStudyRequest& req, const Principal& caller, pb::Study* out);
  grpc::Status Get(int64_t id, pb::Study* out);
  // Newest first; without cells.
  grpc::Status List(const pb::ListStudiesRequest& req, pb::ListStudiesResponse* out);
  grpc::Status Cancel(int64_t id, const Principal& caller, pb::Study* out);
  grpc::Status Resume(int64_t id, const Principal& caller, pb::Study* out);
  // ReevaluateStudy: INVALID_ARGUMENT naming the field for a bad request, FAILED_PRECONDITION
  // while the study runs.
  grpc::Status Reevaluate(int64_t id, const pb::ReevaluateStudyRequest& req,
                          const Principal& caller, pb::Study* out);

  // Advances every running study once, now (the thread does this about once a second).
  void AdvanceAll();

 private:
  struct Active {
    pb::Study study;
    Principal principal;
    std::map<std::string, int> track_index;  // A cell's track label -> its spec track.
    std::map<int, int> refusals;             // Passes a cell's job was refused for now.
  };
  // Fills a.track_index from the spec (once: a track may be a large CSV).
  static void IndexTracks(Active& a);
  void Loop();
  // One pass over a study's cells; true when it changed.
  bool Advance(int64_t id, Active& a);
  grpc::Status Save(int64_t id, const pb::Study& study, bool active);
  grpc::Status LoadStored(int64_t id, pb::Study* out);  // From the store (not the active copy).
  // Resume's and Reevaluate's common part, under mu_: `a.study` loaded, its caller checked;
  // starts it running with its PENDING cells and, when `unfinished_too`, every cell that did not
  // succeed (failed, cancelled) set PENDING again.
  grpc::Status Restart(int64_t id, Active a, pb::Study* out, bool unfinished_too);
  void Fill(pb::Study* study);  // Live progress of running cells.

  ServiceEnv* env_;
  std::mutex mu_;
  std::map<int64_t, Active> active_;
  std::condition_variable cv_;
  bool stop_ = false;
  bool started_ = false;
  std::thread thread_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_STUDIES_H_
