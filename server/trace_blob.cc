#include "server/trace_blob.h"

#include <cstdint>
#include <cstring>

namespace driftlab {
namespace {

constexpr char kMagic[4] = {'D', 'L', 'T', 'R'};
constexpr uint32_t kVersion = 1;

void PutU32(std::string* out, uint32_t v) {
  for (int i = 0; i < 4; ++i) out->push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}

bool GetU32(const std::string& in, size_t* at, uint32_t* v) {
  if (*at + 4 > in.size()) return false;
  *v = 0;
  for (int i = 0; i < 4; ++i)
    *v |= static_cast<uint32_t>(static_cast<uint8_t>(in[*at + i])) << (8 * i);
  *at += 4;
  return true;
}

}  // namespace

Status TraceTable::AddColumn(const std::string& name, const std::vector<double>& column) {
  if (columns.empty()) rows = static_cast<int>(column.size());
  if (static_cast<int>(column.size()) != rows) {
    return Status::InvalidArgument("trace column '" + name + "' has " +
                                   std::to_string(column.size()) + " rows; the table has " +
                                   std::to_string(rows));
  }
  columns.push_back(name);
  values.insert(values.end(), column.begin(), column.end());
  return Status::Ok();
}

std::vector<double> TraceTable::Column(const std::string& name) const {
  for (size_t c = 0; c < columns.size(); ++c) {
    if (columns[c] == name) {
      return std::vector<double>(values.begin() + c * rows, values.begin() + (c + 1) * rows);
    }
  }
  return {};
}

std::string EncodeTraceBlob(const TraceTable& t) {
  static_assert(sizeof(double) == 8, "float64");
  std::string out(kMagic, 4);
  PutU32(&out, kVersion);
  PutU32(&out, static_cast<uint32_t>(t.columns.size()));
  PutU32(&out, static_cast<uint32_t>(t.rows));
  for (const std::string& name : t.columns) {
    const uint16_t n = static_cast<uint16_t>(std::min<size_t>(name.size(), 65535));
    out.push_back(static_cast<char>(n & 0xff));
    out.push_back(static_cast<char>(n >> 8));
    out.append(name, 0, n);
  }
  const size_t at = out.size();
  out.resize(at + t.values.size() * 8);
  // x86-64 and aarch64 are little-endian, as the layout.
  std::memcpy(&out[at], t.values.data(), t.values.size() * 8);
  return out;
}

StatusOr<TraceTable> DecodeTraceBlob(const std::string& in) {
  auto bad = [](const std::string& what) {
    return Status::Internal("trace blob is corrupt: " + what);
  };
  if (in.size() < 16 || std::memcmp(in.data(), kMagic, 4) != 0) return bad("no DLTR header");
  size_t at = 4;
  uint32_t version = 0, cols = 0, rows = 0;
  GetU32(in, &at, &version);
  GetU32(in, &at, &cols);
  GetU32(in, &at, &rows);
  if (version != kVersion)
    return bad("version " + std::to_string(version) + " (this build reads 1)");
  TraceTable t;
  t.rows = static_cast<int>(rows);
  for (uint32_t c = 0; c < cols; ++c) {
    if (at + 2 > in.size()) return bad("truncated column names");
    const size_t n = static_cast<uint8_t>(in[at]) | (static_cast<uint8_t>(in[at + 1]) << 8);
    at += 2;
    if (at + n > in.size()) return bad("truncated column names");
    t.columns.push_back(in.substr(at, n));
    at += n;
  }
  const size_t count = static_cast<size_t>(cols) * rows;
  if (in.size() - at != count * 8) {
    return bad("expected " + std::to_string(count * 8) + " value bytes, found " +
               std::to_string(in.size() - at));
  }
  t.values.resize(count);
  std::memcpy(t.values.data(), in.data() + at, count * 8);
  return t;
}

}  // namespace driftlab
