// Internal to the gRPC layer (never included outside server/*_service.cc, api.cc, service.cc):
// resource names, errors as google.rpc.Status with BadRequest details, timestamps, opaque page
// tokens, and the records of the store as API messages.
#ifndef DRIFTLAB_SERVER_API_H_
#define DRIFTLAB_SERVER_API_H_

#include <grpcpp/grpcpp.h>

#include <cstdint>
#include <map>
#include <memory>
#include <string>

#include "base/status.h"
#include "driftlab/v1/driftlab.grpc.pb.h"
#include "server/store.h"
#include "sim/reward.h"
#include "sim/surface.h"
#include "sim/track.h"

namespace driftlab {
namespace pb = ::driftlab::v1;

// ----- resource names --------------------------------------------------------------------------

// "jobs/3" from ("jobs", 3).
std::string ResourceName(const char* collection, int64_t id);
// The id of "<collection>/<n>" (n >= 1); INVALID_ARGUMENT on `field` otherwise.
StatusOr<int64_t> ParseId(const std::string& name, const char* collection,
                          const std::string& field);
// The id of "<collection>/<id>" with a non-empty id of at most 128 bytes.
StatusOr<std::string> ParseKey(const std::string& name, const char* collection,
                               const std::string& field);
// An optional reference: 0 for an empty string, else ParseId.
StatusOr<int64_t> ParseOptionalId(const std::string& name, const char* collection,
                                  const std::string& field);

// ----- inputs ----------------------------------------------------------------------------------

// The largest track CSV a request may carry.
constexpr size_t kMaxTrackCsvBytes = 8 << 20;
// The largest planning problem (track length / ds_m nodes), checked before any work starts.
constexpr int kMaxPlanNodes = 100000;

// A track from a request: a built-in one by resource name (never a server-side path) or
// uploaded CSV text (at most 8 MiB), with the label runs and laps store: "senato", or for an
// upload "upload:NAME@HASH" (NAME the csv_name, default "track", with every character but
// A-Z a-z 0-9 . _ - as '_'; HASH the first 16 hex digits of the text's SHA-256), so that an upload
// never takes a built-in name. Errors name `field`
// ("job.spec.plan.track") and its sub-fields.
struct TrackInput {
  std::shared_ptr<const Track> track;
  std::string label;
};
StatusOr<TrackInput> TrackFrom(const pb::TrackSource& source, const std::string& field);
// "upload:NAME@HASH" for an uploaded track's text.
std::string UploadLabel(const std::string& name, const std::string& text);
// A catalogue surface from its resource name ("surfaces/gravel"); `fallback` when the name is
// empty. INVALID_ARGUMENT on `field` for a bad name or an unknown surface (naming the known).
StatusOr<Surface> SurfaceFrom(const std::string& name, const std::string& field,
                              const Surface& fallback);
// A list filter's surface: "" for "", else the catalogue name of "surfaces/NAME" (any NAME:
// a filter on an unknown surface matches nothing). INVALID_ARGUMENT on `surface` for a bad name.
StatusOr<std::string> SurfaceFilter(const std::string& name);
// A surface as the API's message (its curve's peak and the planner's slip-ratio bounds).
void ToProto(const SurfaceInfo& info, pb::Surface* out);

// ----- errors ----------------------------------------------------------------------------------

// Maps a Status to the API's error: the same code, and for INVALID_ARGUMENT a google.rpc.Status
// in the details with one BadRequest field violation. Its field is `field_of(s.field())` when
// the map knows the status's field, else the status's field as it is (a request path set by the
// gRPC layer), else `default_field`; the message starts with
// that field path in place of the component's own name ("PlannerOptions.ds_m = 60 ..." becomes
// "job.spec.plan.ds_m = 60 ...").
grpc::Status ToGrpc(const Status& s, const std::string& default_field = "",
                    const std::map<std::string, std::string>& field_of = {});
// The same error as a google.rpc.Status message (for in-band errors and job results).
void ToRpcStatus(const Status& s, google::rpc::Status* out, const std::string& default_field = "",
                 const std::map<std::string, std::string>& field_of = {});
// A StatusCode as gRPC's, and back (codes this project does not use become kInternal).
grpc::StatusCode GrpcCode(StatusCode code);
StatusCode FromGrpcCode(int grpc_code);

// ----- time ------------------------------------------------------------------------------------

// Seconds since the Unix epoch as a Timestamp; leaves `out` unset for 0 (not yet).
void SetTimestamp(double unix_s, google::protobuf::Timestamp* out);

// ----- paging ----------------------------------------------------------------------------------

// Opaque page tokens: a cursor (the sort key of the last row returned) bound to the request's
// filter. Decode fails with INVALID_ARGUMENT on "page_token" for a token of another filter or
// not of this server.
std::string EncodePageToken(const std::string& filter, const std::string& cursor);
StatusOr<std::string> DecodePageToken(const std::string& token, const std::string& filter);
// page_size 0 gives `default_size`; larger than 1000 is capped at 1000; negative is
// INVALID_ARGUMENT.
StatusOr<int> PageSize(int requested, int default_size);

// ----- records as messages ---------------------------------------------------------------------

pb::JobKind ToProto(JobKind k);
JobKind FromProto(pb::JobKind k);
pb::JobState ToProto(JobState s);
JobState FromProto(pb::JobState s);
pb::EndReason EndReasonFromName(const std::string& name);
pb::EndReason ToProto(EndReason r);
// The plant's end reason of `r`; false for one no driven episode ends with (NOT_CONVERGED, an
// unknown number).
bool FromProto(pb::EndReason r, EndReason* out);
void ToProto(const TraceTable& t, pb::Trace* out);
TraceTable FromProto(const pb::Trace& t);
// One lap's statistics (laps = 1).
void ToProto(const LapRecord& l, pb::LapStatistics* out);
// Without the spec (the service adds it where the API returns it).
void ToProto(const JobRecord& j, pb::Job* out);
void ToProto(const RunRecord& r, pb::Run* out);
void ToProto(const LapRecord& l, pb::Lap* out);
void ToProto(const PlanRecord& p, pb::Plan* out);
void ToProto(const ExperimentRecord& e, pb::Experiment* out);

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_API_H_
