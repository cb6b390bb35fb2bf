#include "server/auth.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <openssl/err.h>
#include <openssl/pem.h>
#include <openssl/rand.h>
#include <openssl/sha.h>
#include <openssl/x509.h>
#include <sys/stat.h>

#include <cstdio>
#include <fstream>
#include <memory>
#include <set>
#include <sstream>

namespace driftlab {

const char* ScopeName(Scope s) {
  switch (s) {
    case Scope::kRead:
      return "read";
    case Scope::kRun:
      return "run";
    case Scope::kAdmin:
      return "admin";
    case Scope::kNone:
      break;
  }
  return "none";
}

Principal AnonymousPrincipal() { return {"anonymous", Scope::kAdmin}; }

std::string Sha256Hex(const std::string& data) {
  unsigned char digest[SHA256_DIGEST_LENGTH];
  SHA256(reinterpret_cast<const unsigned char*>(data.data()), data.size(), digest);
  static const char* hex = "0123456789abcdef";
  std::string out;
  for (unsigned char c : digest) {
    out += hex[c >> 4];
    out += hex[c & 15];
  }
  return out;
}

std::string RandomToken() {
  unsigned char bytes[32];
  DRIFTLAB_CHECK(RAND_bytes(bytes, sizeof bytes) == 1);
  static const char* hex = "0123456789abcdef";
  std::string out;
  for (unsigned char c : bytes) {
    out += hex[c >> 4];
    out += hex[c & 15];
  }
  return out;
}

bool ConstantTimeEquals(const std::string& a, const std::string& b) {
  // Walks b whatever a holds; a's bytes are read modulo its length so that a short `a` costs the
  // same as a long one.
  volatile unsigned char diff = a.size() == b.size() ? 0 : 1;
  const size_t n = a.size();
  for (size_t i = 0; i < b.size(); ++i) {
    const unsigned char x = n ? static_cast<unsigned char>(a[i % n]) : 0;
    diff = diff | (x ^ static_cast<unsigned char>(b[i]));
  }
  return diff == 0 && n == b.size();
}

namespace {

bool ValidName(const std::string& s) {
  if (s.empty() || s.size() > 64) return false;
  if (s == AnonymousPrincipal().name) return false;  // Jobs from before tokens are its.
  for (char c : s) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '.' || c == '_' || c == '-' || c == '@';
    if (!ok) return false;
  }
  return true;
}

bool ValidToken(const std::string& s) {
  if (s.size() < 16 || s.size() > 512) return false;
  for (char c : s) {
    if (c <= ' ' || c > '~') return false;
  }
  return true;
}

}  // namespace

StatusOr<TokenTable> TokenTable::Parse(const std::string& text, const std::string& source) {
  TokenTable table;
  std::set<std::string> names;
  std::istringstream in(text);
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    const std::string where = source + ":" + std::to_string(number) + ": ";
    if (const size_t hash = line.find('#'); hash != std::string::npos) line.resize(hash);
    std::istringstream fields(line);
    std::vector<std::string> f;
    for (std::string w; fields >> w;) f.push_back(w);
    if (f.empty()) continue;
    if (f.size() != 3) {
      return Status::InvalidArgument(where + "want 'name token scope', found " +
                                     std::to_string(f.size()) + " field(s)");
    }
    if (!ValidName(f[0])) {
      // A token in the name column must not be echoed: say only what is wrong.
      return Status::InvalidArgument(where +
                                     "the name (first field) must be 1 to 64 of A-Z a-z "
                                     "0-9 . _ - @, and not 'anonymous' (the jobs of a server "
                                     "without tokens)");
    }
    if (!ValidToken(f[1])) {
      // Never echo the token.
      return Status::InvalidArgument(where + "the token of " + f[0] +
                                     " must be 16 to 512 printable characters (e.g. `openssl "
                                     "rand -hex 32`)");
    }
    Scope scope = Scope::kNone;
    if (f[2] == "read") scope = Scope::kRead;
    if (f[2] == "run") scope = Scope::kRun;
    if (f[2] == "admin") scope = Scope::kAdmin;
    if (scope == Scope::kNone) {
      return Status::InvalidArgument(where + "scope " + QuoteInput(f[2], 32) +
                                     ": use read, run or admin");
    }
    if (!names.insert(f[0]).second) {
      return Status::InvalidArgument(where + "principal " + f[0] + " is listed twice");
    }
    for (const Entry& e : table.entries_) {
      if (e.token == f[1]) {
        return Status::InvalidArgument(where + "the token of " + f[0] + " is also " +
                                       e.principal.name + "'s");
      }
    }
    table.entries_.push_back({f[1], {f[0], scope}});
  }
  if (table.entries_.empty()) {
    return Status::InvalidArgument(source + ": no principals (want lines 'name token scope')");
  }
  return table;
}

StatusOr<TokenTable> TokenTable::Load(const std::string& path, std::string* warning) {
  struct stat st {};
  if (stat(path.c_str(), &st) != 0 || !S_ISREG(st.st_mode)) {
    return Status::InvalidArgument("cannot read the token file " + QuoteInput(path));
  }
  if (st.st_size > (1 << 20)) {
    return Status::InvalidArgument("the token file " + QuoteInput(path) + " is over 1 MiB");
  }
  std::ifstream f(path, std::ios::binary);
  if (!f) return Status::InvalidArgument("cannot read the token file " + QuoteInput(path));
  std::ostringstream text;
  text << f.rdbuf();
  if (warning) {
    warning->clear();
    if (st.st_mode & (S_IROTH | S_IWOTH)) {
      *warning = "the token file " + path +
                 " is readable by every user; chmod 0640 (owner root, group driftlab)";
    }
  }
  return Parse(text.str(), path);
}

const Principal* TokenTable::Find(const std::string& token) const {
  const Principal* found = nullptr;
  for (const Entry& e : entries_) {
    // No early exit: every entry is compared.
    if (ConstantTimeEquals(token, e.token)) found = &e.principal;
  }
  return found;
}

namespace {

StatusOr<std::string> ReadPem(const std::string& path, const char* flag) {
  struct stat st {};
  if (stat(path.c_str(), &st) != 0 || !S_ISREG(st.st_mode)) {
    return Status::InvalidArgument(std::string(flag) + " " + QuoteInput(path) +
                                   ": cannot read the file");
  }
  if (st.st_size > (1 << 20)) {
    return Status::InvalidArgument(std::string(flag) + " " + QuoteInput(path) +
                                   ": over 1 MiB, not a PEM file");
  }
  std::ifstream f(path, std::ios::binary);
  std::ostringstream text;
  text << f.rdbuf();
  if (!f || text.str().find("-----BEGIN ") == std::string::npos) {
    return Status::InvalidArgument(std::string(flag) + " " + QuoteInput(path) +
                                   ": not a PEM file (no -----BEGIN line)");
  }
  return text.str();
}

struct BioDeleter {
  void operator()(BIO* b) const { BIO_free(b); }
};
struct X509Deleter {
  void operator()(X509* x) const { X509_free(x); }
};
struct KeyDeleter {
  void operator()(EVP_PKEY* k) const { EVP_PKEY_free(k); }
};

std::unique_ptr<BIO, BioDeleter> Bio(const std::string& pem) {
  return std::unique_ptr<BIO, BioDeleter>(
      BIO_new_mem_buf(pem.data(), static_cast<int>(pem.size())));
}

}  // namespace

StatusOr<TlsFiles> LoadTlsFiles(const std::string& cert_file, const std::string& key_file,
                                const std::string& client_ca_file) {
  TlsFiles out;
  StatusOr<std::string> cert = ReadPem(cert_file, "--tls-cert");
  if (!cert.ok()) return cert.status();
  StatusOr<std::string> key = ReadPem(key_file, "--tls-key");
  if (!key.ok()) return key.status();
  out.cert_pem = *cert;
  out.key_pem = *key;
  std::unique_ptr<X509, X509Deleter> x509(
      PEM_read_bio_X509(Bio(out.cert_pem).get(), nullptr, nullptr, nullptr));
  if (!x509) {
    return Status::InvalidArgument("--tls-cert " + QuoteInput(cert_file) +
                                   ": no certificate in it");
  }
  if (X509_cmp_current_time(X509_get0_notAfter(x509.get())) < 0) {
    return Status::InvalidArgument("--tls-cert " + QuoteInput(cert_file) + ": expired");
  }
  // A passphrase callback that gives none: an encrypted key fails instead of prompting.
  pem_password_cb* no_passphrase = [](char*, int, int, void*) { return 0; };
  std::unique_ptr<EVP_PKEY, KeyDeleter> pkey(
      PEM_read_bio_PrivateKey(Bio(out.key_pem).get(), nullptr, no_passphrase, nullptr));
  ERR_clear_error();
  if (!pkey) {
    return Status::InvalidArgument("--tls-key " + QuoteInput(key_file) +
                                   ": no unencrypted private key in it");
  }
  if (X509_check_private_key(x509.get(), pkey.get()) != 1) {
    return Status::InvalidArgument("--tls-key " + QuoteInput(key_file) +
                                   " is not the key of --tls-cert " + QuoteInput(cert_file));
  }
  if (!client_ca_file.empty()) {
    StatusOr<std::string> ca = ReadPem(client_ca_file, "--tls-client-ca");
    if (!ca.ok()) return ca.status();
    std::unique_ptr<X509, X509Deleter> ca509(
        PEM_read_bio_X509(Bio(*ca).get(), nullptr, nullptr, nullptr));
    if (!ca509) {
      return Status::InvalidArgument("--tls-client-ca " + QuoteInput(client_ca_file) +
                                     ": no certificate in it");
    }
    out.client_ca_pem = *ca;
  }
  return out;
}

bool IsLoopbackListen(const std::string& listen) {
  if (listen.rfind("unix:", 0) == 0 || listen.rfind("unix-abstract:", 0) == 0) return true;
  std::string host;
  if (!listen.empty() && listen[0] == '[') {
    const size_t close = listen.find(']');
    if (close == std::string::npos) return false;
    host = listen.substr(1, close - 1);
  } else {
    const size_t colon = listen.rfind(':');
    host = colon == std::string::npos ? listen : listen.substr(0, colon);
  }
  if (host == "localhost") return true;
  // inet_pton takes only the strict forms (no octal "0127.0.0.1", no short "127.1").
  in_addr v4{};
  if (inet_pton(AF_INET, host.c_str(), &v4) == 1) return (ntohl(v4.s_addr) >> 24) == 127;
  in6_addr v6{};
  if (inet_pton(AF_INET6, host.c_str(), &v6) == 1) {
    if (IN6_IS_ADDR_LOOPBACK(&v6)) return true;
    return IN6_IS_ADDR_V4MAPPED(&v6) && v6.s6_addr[12] == 127;
  }
  return false;
}

}  // namespace driftlab
