// How driftctl reaches a driftlab server: the address, TLS and the bearer token, from flags and
// environment variables (docs/clients.md, "TLS and tokens"). A flag overrides its variable.
//
//   flag               variable                   meaning
//   --server H:P       DRIFTLAB_SERVER            the address (default 127.0.0.1:50051)
//   --ca FILE          DRIFTLAB_CA                PEM of the CA to trust; turns TLS on
//   --tls              DRIFTLAB_TLS=1             TLS with the system's CA roots
//   --client-cert F    DRIFTLAB_CLIENT_CERT       client certificate (PEM), for mutual TLS
//   --client-key F     DRIFTLAB_CLIENT_KEY        its private key (PEM)
//   --tls-server-name  DRIFTLAB_TLS_SERVER_NAME   the name the server's certificate must hold
//   --token-file F     DRIFTLAB_TOKEN_FILE        a file whose first line is the bearer token
//                      DRIFTLAB_TOKEN             the token itself (no flag: argv shows in ps)
#ifndef DRIFTLAB_CLIENT_CLI_CONNECTION_H_
#define DRIFTLAB_CLIENT_CLI_CONNECTION_H_

#include <grpcpp/grpcpp.h>

#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace driftctl {

// The connection flags as given on the command line; unset ones fall back to the environment.
struct ConnectionFlags {
  std::optional<std::string> server;
  std::optional<std::string> ca_file;
  std::optional<std::string> client_cert_file;
  std::optional<std::string> client_key_file;
  std::optional<std::string> server_name;
  std::optional<std::string> token_file;
  bool tls = false;  // --tls
};

// A resolved connection: the files read, the token checked.
struct Connection {
  std::string target;        // "host:port" or any gRPC target
  bool tls = false;          // TLS on: a CA, --tls, DRIFTLAB_TLS=1 or a client certificate
  std::string ca_source;     // "--ca /etc/ca.crt" or "DRIFTLAB_CA=/etc/ca.crt"; "" = system roots
  std::string root_pem;      // the CA's PEM; "" = the system's roots
  std::string cert_pem;      // the client certificate chain (mutual TLS); "" = none
  std::string key_pem;       // its private key
  std::string server_name;   // overrides the name checked in the server's certificate; "" = host
  std::string token;         // the bearer token; "" = none
  std::string token_source;  // where it came from: "--token-file F", "DRIFTLAB_TOKEN", ...
  std::vector<std::string> warnings;  // one line each, for stderr (a group-readable token file,
                                      // a token in clear text to another host)
};

// Looks a variable up; std::getenv in driftctl, a map in tests.
using GetEnv = std::function<const char*(const char*)>;

// Resolves `flags` over the environment and reads the files they name. Returns false with
// *error a one-line message naming the flag or variable and the file ("--ca: cannot read
// /x/ca.crt: No such file or directory") when a setting is unusable: an unreadable file, a
// client certificate without its key (or the reverse), an empty token, a token with characters a
// header cannot carry, or a DRIFTLAB_TLS that is neither 0/1/true/false/yes/no/on/off.
bool ResolveConnection(const ConnectionFlags& flags, const GetEnv& getenv, Connection* out,
                       std::string* error);

// Whether a gRPC target names this machine: localhost, 127.0.0.0/8, ::1 or a unix socket, with
// or without a dns:/ipv4:/ipv6: scheme and a port.
bool IsLoopbackTarget(const std::string& target);

// The channel credentials: TLS with the connection's roots and client certificate, or insecure.
std::shared_ptr<grpc::ChannelCredentials> ChannelCredentials(const Connection& c);

// Adds the connection's settings to channel arguments (the TLS server-name override).
void AddChannelArguments(const Connection& c, grpc::ChannelArguments* args);

// Adds "authorization: Bearer <token>" to a call when the connection has a token. Sent as
// metadata rather than call credentials, which gRPC refuses on an insecure channel (a token over
// plain TCP to loopback is allowed).
void Authorize(const Connection& c, grpc::ClientContext* ctx);

}  // namespace driftctl

#endif  // DRIFTLAB_CLIENT_CLI_CONNECTION_H_
