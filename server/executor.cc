#include "server/executor.h"

#include <unistd.h>

namespace driftlab {
namespace {

class LocalExecutor final : public Executor {
 public:
  const char* name() const override { return "local"; }
  Status Execute(const ExecutableJob& job, JobContext& ctx) override {
    ctx.SetResult([](JobRecord& j) {
      j.executor = "local";
      j.node = HostName();
    });
    return job.body(ctx);
  }
  Status Reattach(const JobRecord& job, JobContext&) override {
    return Status::Aborted("jobs/" + std::to_string(job.id) +
                           " ran in an earlier server process, which stopped");
  }
};

}  // namespace

std::string HostName() {
  char buf[256] = {};
  if (gethostname(buf, sizeof buf - 1) != 0 || buf[0] == '\0') return "localhost";
  return buf;
}

std::unique_ptr<Executor> NewLocalExecutor() { return std::make_unique<LocalExecutor>(); }

}  // namespace driftlab
