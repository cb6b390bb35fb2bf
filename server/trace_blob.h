// Columnar numeric tables (lap traces, plan nodes) and their typed BLOB encoding in the store.
//
// Layout, little-endian: "DLTR", u32 version (1), u32 columns, u32 rows, then per column a u16
// name length and the name, then columns * rows float64 values, column-major.
#ifndef DRIFTLAB_SERVER_TRACE_BLOB_H_
#define DRIFTLAB_SERVER_TRACE_BLOB_H_

#include <string>
#include <vector>

#include "base/status.h"

namespace driftlab {

struct TraceTable {
  std::vector<std::string> columns;
  int rows = 0;
  std::vector<double> values;  // Column-major: values[c * rows + i].

  // Appends a column of `rows` values (the first column sets rows).
  Status AddColumn(const std::string& name, const std::vector<double>& column);
  // The column's values, or an empty vector when there is no such column.
  std::vector<double> Column(const std::string& name) const;
  bool empty() const { return columns.empty(); }
};

std::string EncodeTraceBlob(const TraceTable& table);
// Fails with DATA_LOSS naming what is wrong on a truncated or foreign blob.
StatusOr<TraceTable> DecodeTraceBlob(const std::string& blob);

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_TRACE_BLOB_H_
