// Bad input at the command line: every validation rule of the scene reader, run through
// the real `dempack run` binary. Each case must exit 2 with one message on stderr that
// names the file, the line (where there is one), the key and what is allowed, print
// nothing on stdout, and write nothing: the output folder must not even be created.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cctype>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>
#include "tests/test_io.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using testio::slurp;
using testio::spit;

std::string sh_quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) {
    if (c == '\'') q += "'\\''";
    else q += c;
  }
  return q + "'";
}

struct BadInput {
  std::string name;
  std::string scene;                   // scene.toml
  std::string csv;                     // state.csv, written when not empty
  std::vector<std::string> args;       // extra command-line arguments
  std::vector<std::string> expected;   // parts of the message: file:line, key = value, allowed range
};

void PrintTo(const BadInput& c, std::ostream* os) { *os << c.name; }

const std::string kBox = "[box]\nwidth = \"100 um\"\nheight = \"80 um\"\n";  // lines 1-3
const std::string kCsvScene = kBox + "[particles]\ncsv = \"state.csv\"\n";   // csv on line 5
const std::string kCsvKey = "scene.toml:5: particles.csv = \"state.csv\": ";

const std::vector<BadInput> kCases = {
    {"UnknownKeySuggestsNearest",
     kBox + "[particles]\ncount = 10\n[contact]\nkappa_n = \"1e11 N/m\"\n", "", {},
     {"scene.toml:7: unknown key 'contact.kappa_n' (did you mean 'contact.kn'?)"}},
    {"UnknownOverrideKeySuggestsNearest",
     kBox + "[particles]\ncount = 10\n", "", {"--set", "contact.kapa_n=3"},
     {"override 'contact.kapa_n=3': unknown key 'contact.kapa_n' (did you mean 'contact.kn'?)"}},
    {"MissingCount",
     kBox + "[particles]\nradius = \"2 um\"\n", "", {},
     {"scene.toml: particles.count is missing", "give the number of disks, or explicit particles"}},
    {"MissingListKey",
     kBox + "[[particles.list]]\nx = \"10 um\"\ny = \"5 um\"\n", "", {},
     {"scene.toml:4: particles.list[0]: missing required key 'r'"}},
    {"WrongUnit",
     kBox + "[particles]\ncount = 10\n[contact]\nkn = \"1e11 kg\"\n", "", {},
     {"scene.toml:7: contact.kn = \"1e11 kg\": unit 'kg' has dimension mass", "expected a stiffness such as N/m"}},
    {"MissingUnit",
     kBox + "[particles]\ncount = 10\n[contact]\nkn = 1e11\n", "", {},
     {"scene.toml:7: contact.kn = 1e11: missing unit", "expected a stiffness such as N/m"}},
    {"NegativeRadius",
     kBox + "[particles]\ncount = 10\nradius = \"-2 um\"\n", "", {},
     {"scene.toml:6: particles.radius = \"-2 um\": must be > 0"}},
    {"MuDAboveMuS",
     kBox + "[particles]\ncount = 10\n[contact]\nmu_s = 0.3\nmu_d = 0.5\n", "", {},
     {"scene.toml:8: contact.mu_d = 0.5: must satisfy 0 <= mu_d <= mu_s (contact.mu_s = 0.3)"}},
    {"RMinAboveRMax",
     kBox + "[particles]\ncount = 10\nradius_min = \"3 um\"\nradius_max = \"2 um\"\n", "", {},
     {"scene.toml:6: particles.radius_min = \"3 um\": must be <= particles.radius_max = 2 um"}},
    {"BoxTooSmallForN",
     kBox + "[particles]\ncount = 1000\nradius = \"2 um\"\n", "", {},
     {"scene.toml:5: particles.count = 1000: the box is too small",
      "more than the hexagonal packing limit 0.9069 x W x H = 7255.2 um^2 of the 100 um x 80 um box"}},
    {"DiskWiderThanBox",
     kBox + "[particles]\ncount = 1\nradius = \"45 um\"\n", "", {},
     {"scene.toml:6: particles.radius = \"45 um\": a disk of diameter 90 um does not fit in the 100 um x 80 um box"}},
    {"OverdampedContacts",
     kBox + "[particles]\ncount = 10\nradius = \"1 um\"\n[contact]\ngamma_n = \"1e6 kg/s\"\n", "", {},
     {"scene.toml:8: contact.gamma_n = \"1e6 kg/s\": overdamped contacts",
      "zeta must be < 1, i.e. gamma_n < 8.944e+05 kg/s"}},
    {"CsvBadNumber", kCsvScene, "x,y,r\n1e-5,1e-5,2e-6\n2e-5,abc,2e-6\n", {},
     {kCsvKey, "state.csv:3: column 'y': 'abc' is not a number (SI units, no suffix)"}},
    {"CsvMissingColumn", kCsvScene, "x,y\n1e-5,1e-5\n", {},
     {kCsvKey, "state.csv:1: header lacks the required column 'r' (needs x, y, r)"}},
    {"CsvWrongColumnCount", kCsvScene, "x,y,r\n1e-5,1e-5,2e-6\n2e-5,1e-5\n", {},
     {kCsvKey, "state.csv:3: expected 3 fields, found 2"}},
    {"CsvUnknownColumn", kCsvScene, "x,y,radius\n1e-5,1e-5,2e-6\n", {},
     {kCsvKey, "state.csv:1: unknown column 'radius' (did you mean 'r'?", "columns are x, y, r, vx, vy, theta, omega"}},
    {"CsvParticleOutsideBox", kCsvScene, "x,y,r\n1e-5,1e-5,2e-6\n1e-6,1e-5,2e-6\n", {},
     {kCsvKey, "state.csv:3: disk at (x, y) = (1 um, 10 um) with r = 2 um is not fully inside the 100 um x 80 um box",
      "(needs r <= x <= W - r and r <= y <= H - r)"}},
    {"CsvNegativeRadius", kCsvScene, "x,y,r\n1e-5,1e-5,-2e-6\n", {},
     {kCsvKey, "state.csv:2: r = -2e-06: must be > 0"}},
};

class CliValidation : public testing::TestWithParam<BadInput> {
 protected:
  static void SetUpTestSuite() {
    base_ = fs::temp_directory_path() / ("dempack-clivalid-" + std::to_string(::getpid()));
    fs::remove_all(base_);
    fs::create_directories(base_);
  }
  static void TearDownTestSuite() { fs::remove_all(base_); }
  static inline fs::path base_;
};

TEST_P(CliValidation, ExitsTwoWithOneMessageAndWritesNothing) {
  const BadInput& c = GetParam();
  const fs::path dir = base_ / c.name;
  fs::create_directories(dir);
  spit(dir / "scene.toml", c.scene);
  if (!c.csv.empty()) spit(dir / "state.csv", c.csv);
  const fs::path out = dir / "out";
  std::string cmd = "cd " + sh_quote(dir.string()) + " && " + sh_quote(DEMPACK_BINARY) + " run scene.toml --out " +
                    sh_quote(out.string()) + " --quiet";
  for (const auto& a : c.args) cmd += " " + sh_quote(a);
  cmd += " >stdout 2>stderr";
  const int raw = std::system(cmd.c_str());
  ASSERT_TRUE(WIFEXITED(raw)) << cmd;
  const std::string err = slurp(dir / "stderr");
  EXPECT_EQ(WEXITSTATUS(raw), 2) << err;
  EXPECT_EQ(slurp(dir / "stdout"), "");
  // One message, on one line, that starts with the scene file (or the override).
  ASSERT_FALSE(err.empty());
  EXPECT_EQ(err.find('\n'), err.size() - 1) << "expected exactly one line:\n" << err;
  EXPECT_EQ(err.rfind("dempack: ", 0), 0u) << err;
  for (const auto& part : c.expected) EXPECT_NE(err.find(part), std::string::npos) << "lacks \"" << part << "\":\n" << err;
  EXPECT_FALSE(fs::exists(out)) << "bad input must write nothing";
}

INSTANTIATE_TEST_SUITE_P(BadInput, CliValidation, testing::ValuesIn(kCases),
                         [](const testing::TestParamInfo<BadInput>& info) { return info.param.name; });

}  // namespace
}  // namespace dempack
