// Status and StatusOr<T>: the value types every driftlab library returns for recoverable
// failures (LevelDB style). No exception crosses a library boundary; a failed Status carries a
// message a user can act on (file, line, field, value, allowed range).
#ifndef DRIFTLAB_BASE_STATUS_H_
#define DRIFTLAB_BASE_STATUS_H_

#include <cstdlib>
#include <iostream>
#include <optional>
#include <string>
#include <utility>

namespace driftlab {

// Error categories; the gRPC layer maps each to the status code of the same name.
enum class StatusCode {
  kOk = 0,
  kInvalidArgument,     // The caller's input is malformed or out of range.
  kNotFound,            // A named thing (file, track, id) does not exist.
  kFailedPrecondition,  // The call is valid but not in the current state.
  kResourceExhausted,   // A quota or limit was hit.
  kUnavailable,         // Temporarily refused (e.g. draining).
  kCancelled,           // The caller cancelled the operation.
  kAborted,             // Cut short from outside (e.g. the server stopped while a job ran).
  kInternal,            // A bug or an unexpected numerical failure.
  kPermissionDenied,    // The caller may not do this (its scope or the resource's owner).
};

// Returns the upper-snake-case name of `code` ("INVALID_ARGUMENT").
const char* StatusCodeName(StatusCode code);

class Status {
 public:
  // An OK status.
  Status() = default;
  Status(StatusCode code, std::string message) : code_(code), message_(std::move(message)) {}

  static Status Ok() { return Status(); }
  static Status InvalidArgument(std::string m) {
    return {StatusCode::kInvalidArgument, std::move(m)};
  }
  static Status NotFound(std::string m) { return {StatusCode::kNotFound, std::move(m)}; }
  static Status FailedPrecondition(std::string m) {
    return {StatusCode::kFailedPrecondition, std::move(m)};
  }
  static Status Internal(std::string m) { return {StatusCode::kInternal, std::move(m)}; }
  static Status Cancelled(std::string m) { return {StatusCode::kCancelled, std::move(m)}; }
  static Status Aborted(std::string m) { return {StatusCode::kAborted, std::move(m)}; }
  static Status ResourceExhausted(std::string m) {
    return {StatusCode::kResourceExhausted, std::move(m)};
  }
  static Status Unavailable(std::string m) { return {StatusCode::kUnavailable, std::move(m)}; }
  static Status PermissionDenied(std::string m) {
    return {StatusCode::kPermissionDenied, std::move(m)};
  }

  bool ok() const { return code_ == StatusCode::kOk; }
  StatusCode code() const { return code_; }
  const std::string& message() const { return message_; }
  // The input field the failure is about, as its owner names it ("ds_m", "vehicle.mu"); empty
  // when the failure is not about one field. The gRPC layer maps it to the request's field path.
  const std::string& field() const { return field_; }
  Status WithField(std::string field) const {
    Status s = *this;
    s.field_ = std::move(field);
    return s;
  }

  // "OK" or "INVALID_ARGUMENT: <message>".
  std::string ToString() const;

 private:
  StatusCode code_ = StatusCode::kOk;
  std::string message_;
  std::string field_;
};

// Either a value or a failed Status. Accessing the value of a failed StatusOr is a programmer
// error and aborts.
template <typename T>
class StatusOr {
 public:
  StatusOr(T value) : value_(std::move(value)) {}         // NOLINT: implicit by design.
  StatusOr(Status status) : status_(std::move(status)) {  // NOLINT: implicit by design.
    if (status_.ok()) {
      std::cerr << "StatusOr constructed from an OK Status without a value\n";
      std::abort();
    }
  }

  bool ok() const { return status_.ok(); }
  const Status& status() const { return status_; }

  const T& value() const& {
    CheckOk();
    return *value_;
  }
  T& value() & {
    CheckOk();
    return *value_;
  }
  T&& value() && {
    CheckOk();
    return std::move(*value_);
  }
  const T& operator*() const& { return value(); }
  T& operator*() & { return value(); }
  const T* operator->() const { return &value(); }
  T* operator->() { return &value(); }

 private:
  void CheckOk() const {
    if (!status_.ok()) {
      std::cerr << "StatusOr::value() on error: " << status_.ToString() << "\n";
      std::abort();
    }
  }
  Status status_;
  std::optional<T> value_;
};

// INVALID_ARGUMENT "<owner>.<field> = <value> is out of range <range>" with field() = `field`:
// the one out-of-range message of every Options/Params IsValid() and request check. The value
// prints as FormatNumber does (integers as integers).
Status OutOfRange(const std::string& owner, const std::string& field, double value,
                  const std::string& range);

// `value` for a message: integers (|v| < 2^53) without exponent or decimals ("10000001"),
// anything else with 6 significant digits ("0.05", "1e+20", "nan").
std::string FormatNumber(double value);

// `input` quoted for an error message, cut to `max_bytes` bytes with the full size noted
// ("'abc...' (8192 bytes)"), so that an error never echoes a large input whole.
std::string QuoteInput(const std::string& input, size_t max_bytes = 100);

// Aborts with `message` when `condition` is false: for programmer errors only.
#define DRIFTLAB_CHECK(condition)                                                     \
  do {                                                                                \
    if (!(condition)) {                                                               \
      std::cerr << __FILE__ << ":" << __LINE__ << ": CHECK failed: " #condition "\n"; \
      std::abort();                                                                   \
    }                                                                                 \
  } while (0)

}  // namespace driftlab

#endif  // DRIFTLAB_BASE_STATUS_H_
