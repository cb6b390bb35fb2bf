// Who may call the server: bearer tokens with scopes, loaded from a token file, and the policy
// for where the server may listen. gRPC-free (the gRPC layer reads the metadata and asks here).
//
// Token file (driftlabd serve --auth-tokens FILE): one principal a line, `name token scope`,
// '#' comments and blank lines ignored. Scopes nest: read ⊂ run ⊂ admin.
//   read   every Get, List and Watch method
//   run    read, plus creating and cancelling one's own jobs and driving one's own sessions
//   admin  run, plus cancelling other principals' jobs, closing their sessions, and the
//          server's paths in GetServerInfo
#ifndef DRIFTLAB_SERVER_AUTH_H_
#define DRIFTLAB_SERVER_AUTH_H_

#include <string>
#include <vector>

#include "base/status.h"

namespace driftlab {

enum class Scope { kNone = 0, kRead = 1, kRun = 2, kAdmin = 3 };
const char* ScopeName(Scope s);

// The caller of one request.
struct Principal {
  std::string name;  // The token's name; "anonymous" when the server has no token file.
  Scope scope = Scope::kNone;
  bool may(Scope needed) const { return static_cast<int>(scope) >= static_cast<int>(needed); }
};

// What every request runs as when the server has no tokens (loopback or --insecure).
Principal AnonymousPrincipal();

class TokenTable {
 public:
  // Parses a token file's text; errors name `source` and the line ("tokens:3: ..."), never the
  // token. Names are [A-Za-z0-9._@-]{1,64}; tokens are 16 to 512 printable non-space bytes;
  // names and tokens are unique; at least one principal.
  static StatusOr<TokenTable> Parse(const std::string& text, const std::string& source);
  // Reads and parses FILE. `warning` gets a line when the file is readable by others.
  static StatusOr<TokenTable> Load(const std::string& path, std::string* warning);

  // The principal holding `token`, or nullptr. Compares with every entry in time independent
  // of where (or whether) the token matches.
  const Principal* Find(const std::string& token) const;
  size_t size() const { return entries_.size(); }

 private:
  struct Entry {
    std::string token;
    Principal principal;
  };
  std::vector<Entry> entries_;
};

// SHA-256 of `data` as 64 lowercase hex digits.
std::string Sha256Hex(const std::string& data);
// 32 bytes from the system's CSPRNG as 64 hex digits: a worker token.
std::string RandomToken();

// Whether two strings are equal, in time that depends only on their lengths.
bool ConstantTimeEquals(const std::string& a, const std::string& b);

// The PEM text of the server's TLS files, checked: each file readable and PEM, the certificate
// not expired, the key the certificate's. Errors name the flag and the file.
struct TlsFiles {
  std::string cert_pem, key_pem, client_ca_pem;
};
StatusOr<TlsFiles> LoadTlsFiles(const std::string& cert_file, const std::string& key_file,
                                const std::string& client_ca_file);

// Whether `listen` ("host:port", "[v6]:port", "unix:PATH") only reaches this machine: a
// 127.0.0.0/8 or ::1 address, "localhost", or a Unix socket.
bool IsLoopbackListen(const std::string& listen);

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_AUTH_H_
