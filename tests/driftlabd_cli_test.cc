// End to end: the driftlabd binary's one-shot track commands, their output and exit codes.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>

#include "trainer/sac.h"

namespace {

using driftlab::SacAgent;
using driftlab::SacConfig;

struct CommandResult {
  int exit_code;
  std::string output;  // stdout and stderr together.
};

CommandResult Driftlabd(const std::string& args) {
  const std::string cmd = std::string(DRIFTLAB_BIN_DIR) + "/driftlabd " + args + " 2>&1";
  FILE* pipe = popen(cmd.c_str(), "r");
  EXPECT_NE(pipe, nullptr);
  std::string out;
  std::array<char, 4096> buf;
  while (size_t n = fread(buf.data(), 1, buf.size(), pipe)) out.append(buf.data(), n);
  const int status = pclose(pipe);
  return {WEXITSTATUS(status), out};
}

TEST(DriftlabdCliTest, TrackInfoJsonForABuiltinTrack) {
  const CommandResult r = Driftlabd("track info senato --json");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("\"name\":\"senato\""), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("\"closed\":true"), std::string::npos);
  EXPECT_NE(r.output.find("\"max_smoothing_shift_m\":"), std::string::npos);
  const size_t at = r.output.find("\"length_m\":");
  ASSERT_NE(at, std::string::npos);
  const double length = std::stod(r.output.substr(at + 11));
  EXPECT_NEAR(length, 370.0, 2.0);  // SOURCES.md: senato is 370 m.
}

TEST(DriftlabdCliTest, TrackInfoTextForAFileAndAGeneratedTrack) {
  const std::string path = ::testing::TempDir() + "/cli_circle.csv";
  {
    std::ofstream f(path);
    f << "# a circle of radius 60 m\n";
    for (int i = 0; i < 160; ++i) {
      const double a = 2 * M_PI * i / 160;
      f << 60 * std::cos(a) << "," << 60 * std::sin(a) << ",4,4\n";
    }
  }
  CommandResult r = Driftlabd("track info " + path);
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("closed                yes"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("input points          160"), std::string::npos) << r.output;
  r = Driftlabd("track info hairpin-chain:count=2 --json");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("\"closed\":false"), std::string::npos) << r.output;
}

TEST(DriftlabdCliTest, BadInputGetsExitCodeOneAndALocatedMessage) {
  const std::string path = ::testing::TempDir() + "/cli_bad.csv";
  std::ofstream(path) << "0,0,5,5\n1,0,5,5\n2,zero,5,5\n3,0,5,5\n";
  CommandResult r = Driftlabd("track info " + path);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.output.find(path + ":3: field 2 (y_m) is not a number: 'zero'"), std::string::npos)
      << r.output;
  r = Driftlabd("track info no_such_track");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.output.find("unknown track 'no_such_track'"), std::string::npos) << r.output;
}

TEST(DriftlabdCliTest, UsageErrorsGetExitCodeTwo) {
  EXPECT_EQ(Driftlabd("").exit_code, 2);
  EXPECT_EQ(Driftlabd("frobnicate").exit_code, 2);
  EXPECT_EQ(Driftlabd("track info").exit_code, 2);
  EXPECT_EQ(Driftlabd("track info senato --bogus").exit_code, 2);
  EXPECT_EQ(Driftlabd("track info senato --step").exit_code, 2);
  const CommandResult list = Driftlabd("track list");
  EXPECT_EQ(list.exit_code, 0);
  EXPECT_NE(list.output.find("hairpin-chain"), std::string::npos);
  EXPECT_NE(list.output.find("willow_springs_big_willow"), std::string::npos);
}

// A server that others can reach refuses to start without TLS and tokens (exit 2, saying why);
// bad TLS files and token files are usage errors too, each naming its file.
TEST(DriftlabdCliTest, ServeRefusesAnExposedListenWithoutTlsAndTokens) {
  const std::string db = "--db " + (std::filesystem::temp_directory_path() /
                                    ("driftlabd_cli_serve_" + std::to_string(getpid())) / "x.db")
                                       .string();
  CommandResult r = Driftlabd("serve --listen 0.0.0.0:0 " + db);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("reaches other machines"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--insecure"), std::string::npos) << r.output;
  r = Driftlabd("serve --listen [::]:0 " + db);
  EXPECT_EQ(r.exit_code, 2) << r.output;
  r = Driftlabd("serve --listen 127.0.0.1:0 --tls-cert /nonexistent.crt --tls-key /x.key " + db);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--tls-cert '/nonexistent.crt': cannot read the file"), std::string::npos)
      << r.output;
  r = Driftlabd("serve --listen 127.0.0.1:0 --auth-tokens /nonexistent-tokens " + db);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("cannot read the token file '/nonexistent-tokens'"), std::string::npos)
      << r.output;
  EXPECT_FALSE(std::filesystem::exists(db.substr(5))) << "the store was opened before the checks";
}

TEST(DriftlabdCliTest, PlanWritesACsvAndReportsConvergenceInItsExitCode) {
  const std::string csv = ::testing::TempDir() + "/cli_plan.csv";
  CommandResult r = Driftlabd("plan --track rounded_rectangle --ds 4 --json --out " + csv);
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("\"converged\":true"), std::string::npos) << r.output;
  std::ifstream f(csv);
  std::string line;
  int rows = 0;
  while (std::getline(f, line)) rows += !line.empty() && line[0] != '#';
  EXPECT_GT(rows, 70);  // 315 m at ~4 m.
  // Too few outer iterations to converge: exit code 3, and the summary says so.
  r = Driftlabd("plan --track rounded_rectangle --ds 4 --max-outer 2 --json");
  EXPECT_EQ(r.exit_code, 3) << r.output;
  EXPECT_NE(r.output.find("\"converged\":false"), std::string::npos);
}

TEST(DriftlabdCliTest, PlanBadInputAndUsage) {
  EXPECT_EQ(Driftlabd("plan").exit_code, 2);
  EXPECT_EQ(Driftlabd("plan --help").exit_code, 0);
  EXPECT_EQ(Driftlabd("plan --track senato --threads 2.5").exit_code, 2);
  EXPECT_EQ(Driftlabd("plan --track senato --ds abc").exit_code, 2);
  CommandResult r = Driftlabd("plan --track no_such_track");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.output.find("unknown track"), std::string::npos);
  r = Driftlabd("plan --track senato --ds 0.01");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.output.find("ds_m"), std::string::npos) << r.output;
  r = Driftlabd("plan --track senato --out /nonexistent/dir/plan.csv");
  EXPECT_EQ(r.exit_code, 1);  // Refused before solving.
  EXPECT_NE(r.output.find("cannot write"), std::string::npos);
}

TEST(DriftlabdCliTest, TrainWritesMetricsAndACheckpointThatEvaluateReads) {
  const std::string dir = ::testing::TempDir() + "/cli_train";
  CommandResult r =
      Driftlabd("train --preset cl-rl --track senato --episodes 3 --quiet --out " + dir);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream metrics(dir + "/metrics.jsonl");
  std::string line;
  int episodes = 0;
  while (std::getline(metrics, line))
    episodes += line.find("\"type\":\"episode\"") != std::string::npos;
  EXPECT_EQ(episodes, 3);
  // --resume continues the same run to 5 episodes, appending to the metrics.
  r = Driftlabd("train --preset cl-rl --track senato --episodes 5 --quiet --resume --out " + dir);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("trained 5 episodes"), std::string::npos) << r.output;
  r = Driftlabd("evaluate --policy " + dir + " --track senato --centreline --laps 2 --json");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("\"laps\":2"), std::string::npos) << r.output;
  // The classical baseline laps hairpin-5.
  r = Driftlabd("evaluate --classical --track hairpin-5 --laps 1 --json");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("\"completed\":1"), std::string::npos) << r.output;
}

// A run with settings keeps its best evaluation's policy; evaluate drives it by default, the
// final one when asked, on a randomised plant, and writes every step of every lap.
TEST(DriftlabdCliTest, SettingsTheBestPolicyRandomisedLapsAndTraces) {
  const std::string dir = ::testing::TempDir() + "/cli_best";
  std::filesystem::remove_all(dir);
  CommandResult r = Driftlabd(
      "train --preset cl-rl --track senato --episodes 10 --quiet "
      "--settings observe_vehicle_state=1,eval_laps=2 --out " +
      dir);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream summary(dir + "/summary.json");
  const std::string s((std::istreambuf_iterator<char>(summary)), std::istreambuf_iterator<char>());
  EXPECT_NE(s.find("\"settings\":\"observe_vehicle_state=1,eval_laps=2\""), std::string::npos) << s;
  EXPECT_NE(s.find("\"best_evaluation\":{\"after_episode\":10"), std::string::npos) << s;
  EXPECT_NE(s.find("\"laps\":2"), std::string::npos) << s;
  EXPECT_TRUE(std::filesystem::exists(dir + "/best/checkpoint.pt"));
  const std::string trace = dir + "/laps.csv";
  r = Driftlabd("evaluate --policy " + dir +
                " --track senato --centreline --laps 2 --json "
                "--randomisation 0.2 --trace-out " +
                trace);
  ASSERT_EQ(r.exit_code, 0) << r.output;  // The run's observation (46 values) is rebuilt.
  EXPECT_NE(r.output.find("\"checkpoint\":\"best\""), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("\"randomisation\":0.2"), std::string::npos) << r.output;
  std::ifstream t(trace);
  std::string header, row, last;
  ASSERT_TRUE(std::getline(t, header));
  EXPECT_EQ(header.rfind("lap,time_s,track_s_m,progress_m,", 0), 0u) << header;
  int rows = 0, ends = 0;
  while (std::getline(t, row)) {
    ++rows;
    ends += row.back() != ',';  // The last step of a lap names its end.
  }
  EXPECT_GT(rows, 2);
  EXPECT_EQ(ends, 2);
  r = Driftlabd("evaluate --policy " + dir +
                " --track senato --centreline --laps 1 --json "
                "--checkpoint final");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("\"checkpoint\":\"final\""), std::string::npos) << r.output;
  // A new run in the directory (no --resume) drops the old run's best policy.
  r = Driftlabd("train --preset cl-rl --track senato --episodes 2 --quiet --out " + dir);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_FALSE(std::filesystem::exists(dir + "/best"));
  // Bad values are named.
  r = Driftlabd("train --preset cl-rl --track senato --settings throttle_min=5 --out " + dir);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("throttle_min = '5' is outside [0, 0.9]"), std::string::npos) << r.output;
  r = Driftlabd("evaluate --policy " + dir + " --track senato --randomisation 0.7");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--randomisation needs a number in [0, 0.5]"), std::string::npos);
  r = Driftlabd("evaluate --policy " + dir + " --track senato --checkpoint newest");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--checkpoint is best or final"), std::string::npos);
}

// `timeout -s INT` signals its command and then the command's process group: the same request,
// twice at once. Training still stops cleanly at an episode boundary, checkpoints, writes its
// summary and exits 130; and the summary says how fast it ran and with which kernels.
TEST(DriftlabdCliTest, TrainStopsCleanlyOnADoubledSignal) {
  const std::string dir = ::testing::TempDir() + "/cli_doubled_signal";
  std::filesystem::remove_all(dir);
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    const std::string bin = std::string(DRIFTLAB_BIN_DIR) + "/driftlabd";
    execl(bin.c_str(), bin.c_str(), "train", "--preset", "cl-rl", "--track", "senato", "--episodes",
          "100000", "--quiet", "--out", dir.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  // Wait until it trains (episodes in its metrics), then signal twice.
  for (int i = 0; i < 600; ++i) {
    std::ifstream metrics(dir + "/metrics.jsonl");
    std::string all((std::istreambuf_iterator<char>(metrics)), std::istreambuf_iterator<char>());
    if (all.find("\"type\":\"episode\"") != std::string::npos) break;
    usleep(50000);
  }
  // The second one after the first was surely handled (sent back to back, the two usually merge
  // into one pending signal and hide the case).
  kill(pid, SIGINT);
  usleep(100000);
  kill(pid, SIGINT);
  int status = 0;
  ASSERT_EQ(waitpid(pid, &status, 0), pid);
  ASSERT_TRUE(WIFEXITED(status)) << "killed by signal " << WTERMSIG(status);
  EXPECT_EQ(WEXITSTATUS(status), 130);
  std::ifstream summary(dir + "/summary.json");
  std::string text((std::istreambuf_iterator<char>(summary)), std::istreambuf_iterator<char>());
  EXPECT_NE(text.find("\"cancelled\":true"), std::string::npos) << text;
  EXPECT_NE(text.find("\"run_env_steps_per_s\":"), std::string::npos) << text;
  EXPECT_NE(text.find("\"blas_core\":"), std::string::npos) << text;
  EXPECT_TRUE(std::filesystem::exists(dir + "/checkpoint/checkpoint.pt"));
}

TEST(DriftlabdCliTest, EvaluateRefusesAPolicyOfAnotherObservationSize) {
  auto agent = SacAgent::Create(30, {-0.8, 0.6}, {0.8, 1.0}, SacConfig()).value();
  const std::string path = ::testing::TempDir() + "/obs30.pt";
  ASSERT_TRUE(agent->Save(path).ok());
  const CommandResult r = Driftlabd("evaluate --policy " + path + " --track senato --centreline");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.output.find("takes 30 observations; this environment gives 38"), std::string::npos)
      << r.output;
}

TEST(DriftlabdCliTest, TrainAndEvaluateBadInput) {
  EXPECT_EQ(Driftlabd("train").exit_code, 2);
  EXPECT_EQ(Driftlabd("train --help").exit_code, 0);
  EXPECT_EQ(Driftlabd("train --preset cl-rl --track senato --episodes 0").exit_code, 2);
  CommandResult r = Driftlabd("train --preset ppo --track senato");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.output.find("unknown training preset 'ppo'"), std::string::npos) << r.output;
  EXPECT_EQ(Driftlabd("train --preset cl-rl --track senato --plan x.csv").exit_code, 1);
  EXPECT_EQ(Driftlabd("evaluate --track senato").exit_code, 2);  // Neither policy nor classical.
  r = Driftlabd("evaluate --policy /nonexistent.pt --track senato --centreline");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.output.find("/nonexistent.pt"), std::string::npos) << r.output;
}

}  // namespace
