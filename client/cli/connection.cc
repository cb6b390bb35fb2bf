#include "client/cli/connection.h"

#include <sys/stat.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>

namespace driftctl {
namespace {

// A setting: the flag's value when given, else the variable's when set and not empty. *source
// names where it came from, for messages ("--ca" or "DRIFTLAB_CA").
std::optional<std::string> Setting(const std::optional<std::string>& flag, const char* flag_name,
                                   const GetEnv& getenv, const char* variable,
                                   std::string* source) {
  if (flag) {
    *source = flag_name;
    return flag;
  }
  const char* v = getenv(variable);
  if (v == nullptr || *v == '\0') return std::nullopt;
  *source = variable;
  return std::string(v);
}

// Reads a whole file; false with *error "SOURCE: cannot read PATH: REASON".
bool ReadFile(const std::string& path, const std::string& source, std::string* out,
              std::string* error) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    *error = source + ": cannot read " + path + ": " + std::strerror(errno);
    return false;
  }
  std::ostringstream ss;
  ss << in.rdbuf();
  *out = ss.str();
  return true;
}

std::string Trim(const std::string& s) {
  size_t b = 0, e = s.size();
  while (b < e && std::isspace(static_cast<unsigned char>(s[b]))) ++b;
  while (e > b && std::isspace(static_cast<unsigned char>(s[e - 1]))) --e;
  return s.substr(b, e - b);
}

// Whether a token can go in a header value: visible ASCII (RFC 6750's b64token is narrower).
bool HeaderSafe(const std::string& token) {
  return std::all_of(token.begin(), token.end(), [](char c) { return c > 0x20 && c < 0x7f; });
}

}  // namespace

bool IsLoopbackTarget(const std::string& target) {
  std::string t = target;
  if (t.rfind("unix:", 0) == 0 || t.rfind("unix-abstract:", 0) == 0) return true;
  // dns://AUTHORITY/host:port and dns:///host:port: the part after the authority.
  if (t.rfind("dns://", 0) == 0) {
    const size_t slash = t.find('/', 6);
    t = slash == std::string::npos ? "" : t.substr(slash + 1);
  } else {
    for (const char* scheme : {"dns:", "ipv4:", "ipv6:"}) {
      if (t.rfind(scheme, 0) == 0) {
        t = t.substr(std::strlen(scheme));
        break;
      }
    }
  }
  t = t.substr(0, t.find(','));  // ipv4:a:p,b:p: the first address.
  std::string host;
  if (!t.empty() && t[0] == '[') {
    host = t.substr(1, t.find(']') == std::string::npos ? std::string::npos : t.find(']') - 1);
  } else if (std::count(t.begin(), t.end(), ':') == 1) {
    host = t.substr(0, t.find(':'));
  } else {
    host = t;  // No port, or a bare IPv6 address.
  }
  std::transform(host.begin(), host.end(), host.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return host == "localhost" || host == "::1" || host == "0:0:0:0:0:0:0:1" ||
         host.rfind("127.", 0) == 0;
}

bool ResolveConnection(const ConnectionFlags& flags, const GetEnv& getenv, Connection* out,
                       std::string* error) {
  Connection c;
  std::string source;
  c.target = Setting(flags.server, "--server", getenv, "DRIFTLAB_SERVER", &source)
                 .value_or("127.0.0.1:50051");

  if (flags.tls) {
    c.tls = true;
  } else if (const char* v = getenv("DRIFTLAB_TLS"); v != nullptr && *v != '\0') {
    std::string w = v;
    std::transform(w.begin(), w.end(), w.begin(),
                   [](unsigned char ch) { return static_cast<char>(std::tolower(ch)); });
    if (w == "1" || w == "true" || w == "yes" || w == "on") {
      c.tls = true;
    } else if (!(w == "0" || w == "false" || w == "no" || w == "off")) {
      *error = std::string("DRIFTLAB_TLS: '") + v + "' is not 1 or 0";
      return false;
    }
  }

  if (auto ca = Setting(flags.ca_file, "--ca", getenv, "DRIFTLAB_CA", &source)) {
    if (!ReadFile(*ca, source, &c.root_pem, error)) return false;
    if (c.root_pem.find("-----BEGIN CERTIFICATE-----") == std::string::npos) {
      *error = source + ": " + *ca + " holds no PEM certificate (-----BEGIN CERTIFICATE-----)";
      return false;
    }
    c.ca_source = source + " " + *ca;
    c.tls = true;
  }

  std::string cert_source, key_source;
  auto cert = Setting(flags.client_cert_file, "--client-cert", getenv, "DRIFTLAB_CLIENT_CERT",
                      &cert_source);
  auto key =
      Setting(flags.client_key_file, "--client-key", getenv, "DRIFTLAB_CLIENT_KEY", &key_source);
  if (cert.has_value() != key.has_value()) {
    *error = cert ? cert_source + " needs a key as well (--client-key or DRIFTLAB_CLIENT_KEY)"
                  : key_source +
                        " needs a certificate as well (--client-cert or "
                        "DRIFTLAB_CLIENT_CERT)";
    return false;
  }
  if (cert) {
    if (!ReadFile(*cert, cert_source, &c.cert_pem, error)) return false;
    if (!ReadFile(*key, key_source, &c.key_pem, error)) return false;
    c.tls = true;
  }
  if (auto name = Setting(flags.server_name, "--tls-server-name", getenv,
                          "DRIFTLAB_TLS_SERVER_NAME", &source)) {
    c.server_name = *name;
  }

  // The token: --token-file, else DRIFTLAB_TOKEN, else DRIFTLAB_TOKEN_FILE.
  std::optional<std::string> token_file = flags.token_file;
  std::string file_source = "--token-file";
  if (!token_file) {
    if (const char* v = getenv("DRIFTLAB_TOKEN"); v != nullptr && *v != '\0') {
      c.token = Trim(v);
      c.token_source = "DRIFTLAB_TOKEN";
      if (c.token.empty()) {
        *error = "DRIFTLAB_TOKEN holds only blanks";
        return false;
      }
    } else {
      token_file = Setting(std::nullopt, "", getenv, "DRIFTLAB_TOKEN_FILE", &file_source);
    }
  }
  if (token_file) {
    std::string text;
    if (!ReadFile(*token_file, file_source, &text, error)) return false;
    c.token = Trim(text.substr(0, text.find('\n')));
    c.token_source = file_source + " " + *token_file;
    if (c.token.empty()) {
      *error =
          file_source + ": the first line of " + *token_file + " is empty (it holds the token)";
      return false;
    }
    struct stat st;
    if (stat(token_file->c_str(), &st) == 0 && (st.st_mode & 077) != 0) {
      char mode[8];
      std::snprintf(mode, sizeof mode, "%03o", static_cast<unsigned>(st.st_mode & 0777));
      c.warnings.push_back("the token file " + *token_file + " is open to group or others (mode " +
                           mode + "); chmod 600 " + *token_file);
    }
  }
  if (!c.token.empty() && !HeaderSafe(c.token)) {
    *error = c.token_source + ": the token holds a blank or a non-ASCII character";
    return false;
  }
  if (!c.token.empty() && !c.tls && !IsLoopbackTarget(c.target)) {
    c.warnings.push_back("the token goes to " + c.target +
                         " in clear text (no TLS); give --ca FILE or --tls");
  }
  *out = std::move(c);
  return true;
}

std::shared_ptr<grpc::ChannelCredentials> ChannelCredentials(const Connection& c) {
  if (!c.tls) return grpc::InsecureChannelCredentials();
  grpc::SslCredentialsOptions o;
  o.pem_root_certs = c.root_pem;
  o.pem_cert_chain = c.cert_pem;
  o.pem_private_key = c.key_pem;
  return grpc::SslCredentials(o);
}

void AddChannelArguments(const Connection& c, grpc::ChannelArguments* args) {
  if (c.tls && !c.server_name.empty()) args->SetSslTargetNameOverride(c.server_name);
}

void Authorize(const Connection& c, grpc::ClientContext* ctx) {
  if (!c.token.empty()) ctx->AddMetadata("authorization", "Bearer " + c.token);
}

}  // namespace driftctl
