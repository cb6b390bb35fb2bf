// Minimal JSON helpers for the one-shot commands and summaries.
#ifndef DRIFTLAB_BASE_JSON_H_
#define DRIFTLAB_BASE_JSON_H_

#include <cstdio>
#include <string>

namespace driftlab {

// Escapes `s` as a JSON string literal, quotes included.
inline std::string JsonString(const std::string& s) {
  std::string out = "\"";
  for (const char c : s) {
    switch (c) {
      case '"':
        out += "\\\"";
        break;
      case '\\':
        out += "\\\\";
        break;
      case '\n':
        out += "\\n";
        break;
      case '\t':
        out += "\\t";
        break;
      case '\r':
        out += "\\r";
        break;
      default:
        if (static_cast<unsigned char>(c) < 0x20) {
          char buf[8];
          std::snprintf(buf, sizeof buf, "\\u%04x", c);
          out += buf;
        } else {
          out += c;
        }
    }
  }
  return out + "\"";
}

}  // namespace driftlab

#endif  // DRIFTLAB_BASE_JSON_H_
