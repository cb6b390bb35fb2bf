// The worker RPC's messages (proto/driftlab/v1: WorkerService) to and from the store's records,
// for both ends: the server's worker service and `driftlabd worker` (traces and lap statistics
// as server/api.h converts them). Every field of a record
// travels (a worker's plan or lap is stored as a local job's would be).
#ifndef DRIFTLAB_SERVER_WORKER_WIRE_H_
#define DRIFTLAB_SERVER_WORKER_WIRE_H_

#include "driftlab/v1/driftlab.pb.h"
#include "server/store.h"

namespace driftlab {

namespace pb = ::driftlab::v1;

void ToWire(const PlanRecord& p, pb::WorkerPlan* out);
PlanRecord FromWire(const pb::WorkerPlan& p);
void ToWire(const LapRecord& l, pb::WorkerLap* out);
LapRecord FromWire(const pb::WorkerLap& l);
// A job's result fields (plan_id ... statistics), nothing else.
void ResultToWire(const JobRecord& j, pb::WorkerResult* out);
void ApplyResult(const pb::WorkerResult& r, JobRecord* j);
// A run and its latest checkpoint (path empty: none).
void ToWire(const RunRecord& r, const CheckpointRecord& latest, pb::WorkerRun* out);

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_WORKER_WIRE_H_
