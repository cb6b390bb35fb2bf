#include "server/auth.h"

#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>

namespace driftlab {
namespace {

const std::string kAlice = "alice-token-0123456789abcdef";
const std::string kBob = "bob-token-0123456789abcdef00";

TEST(TokenTableTest, ParsesPrincipalsWithScopesCommentsAndBlankLines) {
  StatusOr<TokenTable> t = TokenTable::Parse(
      "# name token scope\n\nalice " + kAlice + " admin  # the lead\n  bob\t" + kBob + " read\n",
      "tokens");
  ASSERT_TRUE(t.ok()) << t.status().message();
  EXPECT_EQ(t->size(), 2u);
  const Principal* a = t->Find(kAlice);
  ASSERT_NE(a, nullptr);
  EXPECT_EQ(a->name, "alice");
  EXPECT_EQ(a->scope, Scope::kAdmin);
  const Principal* b = t->Find(kBob);
  ASSERT_NE(b, nullptr);
  EXPECT_EQ(b->name, "bob");
  EXPECT_TRUE(b->may(Scope::kRead));
  EXPECT_FALSE(b->may(Scope::kRun));
  EXPECT_FALSE(b->may(Scope::kAdmin));
  EXPECT_EQ(t->Find(""), nullptr);
  EXPECT_EQ(t->Find(kAlice.substr(0, kAlice.size() - 1)), nullptr);  // A prefix is not the token.
  EXPECT_EQ(t->Find(kAlice + "x"), nullptr);
  EXPECT_EQ(t->Find("Bearer " + kAlice), nullptr);
}

TEST(TokenTableTest, ScopesNest) {
  const Principal run{"r", Scope::kRun};
  EXPECT_TRUE(run.may(Scope::kRead));
  EXPECT_TRUE(run.may(Scope::kRun));
  EXPECT_FALSE(run.may(Scope::kAdmin));
  EXPECT_TRUE(AnonymousPrincipal().may(Scope::kAdmin));
}

TEST(TokenTableTest, BadLinesNameTheFileAndLineButNeverTheToken) {
  struct Case {
    std::string text, want;
  };
  const std::vector<Case> cases = {
      {"alice " + kAlice, "tokens:1: want 'name token scope', found 2 field(s)"},
      {"\nalice " + kAlice + " root", "tokens:2: scope 'root': use read, run or admin"},
      {"al/ice " + kAlice + " run", "tokens:1: the name (first field) must be"},
      {"anonymous " + kAlice + " run", "and not 'anonymous'"},
      {kAlice + "/x " + kBob + " run", "tokens:1: the name (first field) must be"},
      {"alice short run", "tokens:1: the token of alice must be 16 to 512 printable"},
      {"alice " + kAlice + " run\nalice " + kBob + " run",
       "tokens:2: principal alice is listed twice"},
      {"alice " + kAlice + " run\nbob " + kAlice + " run",
       "tokens:2: the token of bob is also alice's"},
      {"# nothing\n", "tokens: no principals"},
  };
  for (const Case& c : cases) {
    StatusOr<TokenTable> t = TokenTable::Parse(c.text, "tokens");
    ASSERT_FALSE(t.ok()) << c.text;
    EXPECT_EQ(t.status().code(), StatusCode::kInvalidArgument);
    EXPECT_NE(t.status().message().find(c.want), std::string::npos) << t.status().message();
    EXPECT_EQ(t.status().message().find(kAlice), std::string::npos) << t.status().message();
    EXPECT_EQ(t.status().message().find(kBob), std::string::npos) << t.status().message();
  }
}

TEST(TokenTableTest, LoadWarnsWhenOthersCanReadTheFile) {
  const std::string path =
      std::filesystem::temp_directory_path() / ("driftlab_auth_test_" + std::to_string(getpid()));
  std::ofstream(path) << "alice " << kAlice << " run\n";
  std::string warning;
  chmod(path.c_str(), 0640);
  ASSERT_TRUE(TokenTable::Load(path, &warning).ok());
  EXPECT_EQ(warning, "");
  chmod(path.c_str(), 0644);
  ASSERT_TRUE(TokenTable::Load(path, &warning).ok());
  EXPECT_NE(warning.find("readable by every user"), std::string::npos) << warning;
  std::filesystem::remove(path);
  StatusOr<TokenTable> gone = TokenTable::Load(path, &warning);
  ASSERT_FALSE(gone.ok());
  EXPECT_NE(gone.status().message().find("cannot read the token file"), std::string::npos);
}

// Against std::string's own comparison, on random strings of close lengths and contents.
TEST(ConstantTimeEqualsTest, AgreesWithOperatorEquals) {
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> len(0, 6), byte(0, 2);
  for (int i = 0; i < 20000; ++i) {
    std::string a(len(rng), 'a'), b(len(rng), 'a');
    for (char& c : a) c = static_cast<char>('a' + byte(rng));
    for (char& c : b) c = static_cast<char>('a' + byte(rng));
    ASSERT_EQ(ConstantTimeEquals(a, b), a == b) << "'" << a << "' '" << b << "'";
  }
}

TEST(ListenPolicyTest, LoopbackAddressesOnly) {
  for (const char* l : {"127.0.0.1:50051", "127.3.2.1:0", "localhost:1", "[::1]:50051",
                        "[::ffff:127.0.0.1]:1", "unix:/run/driftlab.sock"}) {
    EXPECT_TRUE(IsLoopbackListen(l)) << l;
  }
  for (const char* l :
       {"0.0.0.0:50051", "[::]:50051", ":50051", "10.0.0.2:1", "128.0.0.1:1", "example.org:50051",
        "127.0.0.1.example.org:1", "[::ffff:10.0.0.1]:1", "256.0.0.1:1", "127.0.0.1x:1",
        "0127.0.0.1:1", "127.1:1", " 127.0.0.1:1", "[::2]:1"}) {
    EXPECT_FALSE(IsLoopbackListen(l)) << l;
  }
}

}  // namespace
}  // namespace driftlab
