#include "client/cli/connection.h"

#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cstdlib>
#include <fstream>
#include <map>
#include <string>
#include <vector>

namespace driftctl {
namespace {

// A scratch directory, removed with its files at the end of the test.
class Scratch {
 public:
  Scratch() {
    char templ[] = "/tmp/driftctl_connection_test.XXXXXX";
    dir_ = mkdtemp(templ);
  }
  ~Scratch() {
    for (const std::string& f : files_) unlink(f.c_str());
    rmdir(dir_.c_str());
  }
  // Writes `text` to DIR/name with `mode` and returns the path.
  std::string File(const std::string& name, const std::string& text, mode_t mode = 0600) {
    const std::string path = dir_ + "/" + name;
    std::ofstream(path) << text;
    chmod(path.c_str(), mode);
    files_.push_back(path);
    return path;
  }

 private:
  std::string dir_;
  std::vector<std::string> files_;
};

constexpr const char* kPem = "-----BEGIN CERTIFICATE-----\nMIIB\n-----END CERTIFICATE-----\n";

// Resolves flags over the variables in `env`; the error text when it fails.
struct Resolved {
  bool ok;
  Connection c;
  std::string error;
};
Resolved Resolve(const ConnectionFlags& flags, const std::map<std::string, std::string>& env) {
  Resolved r;
  r.ok = ResolveConnection(
      flags,
      [&](const char* name) -> const char* {
        auto it = env.find(name);
        return it == env.end() ? nullptr : it->second.c_str();
      },
      &r.c, &r.error);
  return r;
}

TEST(IsLoopbackTarget, NamesThisMachineInEveryForm) {
  for (const char* t :
       {"127.0.0.1:50051", "127.1.2.3:1", "localhost:50051", "LOCALHOST:1", "[::1]:50051", "::1",
        "dns:///localhost:50051", "dns:localhost:1", "ipv4:127.0.0.1:50051", "ipv6:[::1]:50051",
        "unix:/run/driftlab.sock", "localhost"}) {
    EXPECT_TRUE(IsLoopbackTarget(t)) << t;
  }
  for (const char* t :
       {"10.0.0.1:50051", "example.org:443", "dns:///example.org:443", "[2001:db8::1]:50051",
        "ipv4:192.0.2.1:1", "127example.org:1", "localhost.example.org:1", "0.0.0.0:50051"}) {
    EXPECT_FALSE(IsLoopbackTarget(t)) << t;
  }
}

TEST(ResolveConnection, DefaultsToInsecureLoopbackWithoutToken) {
  const Resolved r = Resolve({}, {});
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(r.c.target, "127.0.0.1:50051");
  EXPECT_FALSE(r.c.tls);
  EXPECT_TRUE(r.c.token.empty());
  EXPECT_TRUE(r.c.warnings.empty());
}

TEST(ResolveConnection, FlagsOverrideVariables) {
  Scratch s;
  const std::string env_ca = s.File("env.crt", kPem), flag_ca = s.File("flag.crt", kPem);
  ConnectionFlags f;
  f.server = "localhost:7";
  f.ca_file = flag_ca;
  f.server_name = "flag.name";
  const Resolved r = Resolve(f, {{"DRIFTLAB_SERVER", "127.0.0.1:9"},
                                 {"DRIFTLAB_CA", env_ca},
                                 {"DRIFTLAB_TLS_SERVER_NAME", "env.name"}});
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(r.c.target, "localhost:7");
  EXPECT_TRUE(r.c.tls);
  EXPECT_EQ(r.c.ca_source, "--ca " + flag_ca);
  EXPECT_EQ(r.c.server_name, "flag.name");
  const Resolved e = Resolve({}, {{"DRIFTLAB_CA", env_ca}});
  ASSERT_TRUE(e.ok) << e.error;
  EXPECT_EQ(e.c.ca_source, "DRIFTLAB_CA " + env_ca);
  EXPECT_EQ(e.c.root_pem, kPem);
}

TEST(ResolveConnection, MissingCaFileIsNamedWithItsSource) {
  ConnectionFlags f;
  f.ca_file = "/nonexistent/ca.crt";
  Resolved r = Resolve(f, {});
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.error, "--ca: cannot read /nonexistent/ca.crt: No such file or directory");
  r = Resolve({}, {{"DRIFTLAB_CA", "/nonexistent/env.crt"}});
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.error, "DRIFTLAB_CA: cannot read /nonexistent/env.crt: No such file or directory");
}

TEST(ResolveConnection, CaFileWithoutCertificateIsRefused) {
  Scratch s;
  ConnectionFlags f;
  f.ca_file = s.File("token-by-mistake", "abc\n");
  const Resolved r = Resolve(f, {});
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.error.find("holds no PEM certificate"), std::string::npos) << r.error;
}

TEST(ResolveConnection, TlsSwitchAndVariable) {
  ConnectionFlags f;
  f.tls = true;
  EXPECT_TRUE(Resolve(f, {}).c.tls);
  for (const char* on : {"1", "true", "YES", "on"}) {
    EXPECT_TRUE(Resolve({}, {{"DRIFTLAB_TLS", on}}).c.tls) << on;
  }
  for (const char* off : {"0", "false", "no", "off", ""}) {
    const Resolved r = Resolve({}, {{"DRIFTLAB_TLS", off}});
    EXPECT_TRUE(r.ok && !r.c.tls) << off;
  }
  const Resolved bad = Resolve({}, {{"DRIFTLAB_TLS", "maybe"}});
  EXPECT_FALSE(bad.ok);
  EXPECT_EQ(bad.error, "DRIFTLAB_TLS: 'maybe' is not 1 or 0");
  // The system's roots: no PEM of our own.
  EXPECT_TRUE(Resolve(f, {}).c.root_pem.empty());
}

TEST(ResolveConnection, ClientCertificateNeedsItsKeyAndTurnsTlsOn) {
  Scratch s;
  const std::string cert = s.File("client.crt", kPem), key = s.File("client.key", "KEY");
  ConnectionFlags f;
  f.client_cert_file = cert;
  Resolved r = Resolve(f, {});
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.error.find("--client-cert needs a key"), std::string::npos) << r.error;
  r = Resolve({}, {{"DRIFTLAB_CLIENT_KEY", key}});
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.error.find("DRIFTLAB_CLIENT_KEY needs a certificate"), std::string::npos) << r.error;
  r = Resolve(f, {{"DRIFTLAB_CLIENT_KEY", key}});
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_TRUE(r.c.tls);
  EXPECT_EQ(r.c.cert_pem, kPem);
  EXPECT_EQ(r.c.key_pem, "KEY");
}

TEST(ResolveConnection, TokenFileFirstLineTrimmed) {
  Scratch s;
  ConnectionFlags f;
  f.token_file = s.File("token", "  s3cret-token \t\nsecond line\n");
  const Resolved r = Resolve(f, {});
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(r.c.token, "s3cret-token");
  EXPECT_EQ(r.c.token_source, "--token-file " + *f.token_file);
  EXPECT_TRUE(r.c.warnings.empty());
}

TEST(ResolveConnection, TokenFileOpenToOthersWarns) {
  Scratch s;
  ConnectionFlags f;
  f.token_file = s.File("token", "t0k\n", 0644);
  const Resolved r = Resolve(f, {});
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(r.c.token, "t0k");
  ASSERT_EQ(r.c.warnings.size(), 1u);
  EXPECT_NE(r.c.warnings[0].find("mode 644"), std::string::npos) << r.c.warnings[0];
  EXPECT_NE(r.c.warnings[0].find("chmod 600 " + *f.token_file), std::string::npos);
}

TEST(ResolveConnection, TokenPrecedence) {
  Scratch s;
  const std::string flag_file = s.File("flag", "from-flag"), env_file = s.File("env", "from-file");
  ConnectionFlags f;
  f.token_file = flag_file;
  EXPECT_EQ(Resolve(f, {{"DRIFTLAB_TOKEN", "from-env"}, {"DRIFTLAB_TOKEN_FILE", env_file}}).c.token,
            "from-flag");
  Resolved r = Resolve({}, {{"DRIFTLAB_TOKEN", "from-env"}, {"DRIFTLAB_TOKEN_FILE", env_file}});
  EXPECT_EQ(r.c.token, "from-env");
  EXPECT_EQ(r.c.token_source, "DRIFTLAB_TOKEN");
  r = Resolve({}, {{"DRIFTLAB_TOKEN_FILE", env_file}});
  EXPECT_EQ(r.c.token, "from-file");
  EXPECT_EQ(r.c.token_source, "DRIFTLAB_TOKEN_FILE " + env_file);
}

TEST(ResolveConnection, UnusableTokensAreRefused) {
  Scratch s;
  ConnectionFlags f;
  f.token_file = s.File("empty", "\nsecond\n");
  Resolved r = Resolve(f, {});
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.error.find("is empty"), std::string::npos) << r.error;
  f.token_file = "/nonexistent/token";
  r = Resolve(f, {});
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.error, "--token-file: cannot read /nonexistent/token: No such file or directory");
  r = Resolve({}, {{"DRIFTLAB_TOKEN", "two words"}});
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.error, "DRIFTLAB_TOKEN: the token holds a blank or a non-ASCII character");
  // The message never holds the token itself.
  EXPECT_EQ(r.error.find("two words"), std::string::npos);
}

TEST(ResolveConnection, TokenInClearTextToAnotherHostWarns) {
  Resolved r = Resolve({}, {{"DRIFTLAB_TOKEN", "t"}, {"DRIFTLAB_SERVER", "192.0.2.1:50051"}});
  ASSERT_TRUE(r.ok) << r.error;
  ASSERT_EQ(r.c.warnings.size(), 1u);
  EXPECT_NE(r.c.warnings[0].find("in clear text"), std::string::npos) << r.c.warnings[0];
  // Loopback, or TLS: no warning.
  EXPECT_TRUE(Resolve({}, {{"DRIFTLAB_TOKEN", "t"}}).c.warnings.empty());
  r = Resolve(
      {}, {{"DRIFTLAB_TOKEN", "t"}, {"DRIFTLAB_SERVER", "192.0.2.1:50051"}, {"DRIFTLAB_TLS", "1"}});
  EXPECT_TRUE(r.ok && r.c.warnings.empty());
}

}  // namespace
}  // namespace driftctl
