#include "server/store.h"

namespace driftlab {
namespace {

Status NoStudies() {
  return Status::FailedPrecondition("this store keeps no studies (a worker's store)");
}

}  // namespace

StatusOr<int64_t> Store::CreateStudy(const StudyRecord&) { return NoStudies(); }
Status Store::UpdateStudy(const StudyRecord&) { return NoStudies(); }
StatusOr<StudyRecord> Store::GetStudy(int64_t) { return NoStudies(); }
StatusOr<std::optional<StudyRecord>> Store::FindStudyByRequestId(const std::string&,
                                                                 const std::string&) {
  return NoStudies();
}
StatusOr<std::vector<StudyRecord>> Store::ListStudies(int64_t, int, bool) { return NoStudies(); }

}  // namespace driftlab
