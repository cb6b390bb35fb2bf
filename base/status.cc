#include "base/status.h"

#include <cmath>
#include <sstream>

namespace driftlab {

const char* StatusCodeName(StatusCode code) {
  switch (code) {
    case StatusCode::kOk:
      return "OK";
    case StatusCode::kInvalidArgument:
      return "INVALID_ARGUMENT";
    case StatusCode::kNotFound:
      return "NOT_FOUND";
    case StatusCode::kFailedPrecondition:
      return "FAILED_PRECONDITION";
    case StatusCode::kResourceExhausted:
      return "RESOURCE_EXHAUSTED";
    case StatusCode::kUnavailable:
      return "UNAVAILABLE";
    case StatusCode::kCancelled:
      return "CANCELLED";
    case StatusCode::kAborted:
      return "ABORTED";
    case StatusCode::kInternal:
      return "INTERNAL";
    case StatusCode::kPermissionDenied:
      return "PERMISSION_DENIED";
  }
  return "UNKNOWN";
}

Status OutOfRange(const std::string& owner, const std::string& field, double value,
                  const std::string& range) {
  const std::string name = owner.empty() ? field : owner + "." + field;
  return Status::InvalidArgument(name + " = " + FormatNumber(value) + " is out of range " + range)
      .WithField(field);
}

std::string FormatNumber(double value) {
  if (std::isfinite(value) && value == std::floor(value) && std::fabs(value) < 9007199254740992.0) {
    return std::to_string(static_cast<long long>(value));
  }
  std::ostringstream os;
  os << value;
  return os.str();
}

std::string QuoteInput(const std::string& input, size_t max_bytes) {
  if (input.size() <= max_bytes) return "'" + input + "'";
  size_t cut = max_bytes;
  // Do not split a UTF-8 sequence.
  while (cut > 0 && (static_cast<unsigned char>(input[cut]) & 0xC0) == 0x80) --cut;
  return "'" + input.substr(0, cut) + "...' (" + std::to_string(input.size()) + " bytes)";
}

std::string Status::ToString() const {
  if (ok()) return "OK";
  return std::string(StatusCodeName(code_)) + ": " + message_;
}

}  // namespace driftlab
