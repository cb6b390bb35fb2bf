#include "base/status.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>

namespace driftlab {
namespace {

TEST(FormatNumberTest, IntegersPrintWithoutExponent) {
  EXPECT_EQ(FormatNumber(10000001), "10000001");
  EXPECT_EQ(FormatNumber(-3), "-3");
  EXPECT_EQ(FormatNumber(0), "0");
  EXPECT_EQ(FormatNumber(0.05), "0.05");
  EXPECT_EQ(FormatNumber(1e20), "1e+20");
  EXPECT_EQ(FormatNumber(std::nan("")), "nan");
}

TEST(OutOfRangeTest, NamesOwnerFieldValueAndRange) {
  const Status s = OutOfRange("TrainerConfig", "episodes", 10000001, "[0, 10000000]");
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(s.message(), "TrainerConfig.episodes = 10000001 is out of range [0, 10000000]");
  EXPECT_EQ(s.field(), "episodes");
  EXPECT_EQ(OutOfRange("", "page_size", -1, "[0, 1000]").message(),
            "page_size = -1 is out of range [0, 1000]");
}

TEST(QuoteInputTest, CutsLongInputsAndNotesTheirSize) {
  EXPECT_EQ(QuoteInput("senato"), "'senato'");
  const std::string big(8192, 'x');
  const std::string q = QuoteInput(big);
  EXPECT_LT(q.size(), 130u);
  EXPECT_NE(q.find("(8192 bytes)"), std::string::npos);
  // A multi-byte character at the cut is not split.
  const std::string utf8 = std::string(99, 'a') + "\xc3\xa9" + std::string(10, 'b');
  EXPECT_EQ(QuoteInput(utf8).substr(0, 101), "'" + std::string(99, 'a') + ".");
}

}  // namespace
}  // namespace driftlab
