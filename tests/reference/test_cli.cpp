// `afg trace` end to end: the command-line tool writes a trace that matches the golden one, and reports usage and
// runtime errors with exit codes 2 and 1. The tool's path comes from the environment (AFG_CLI, set by CMake).
#include <doctest/doctest.h>

#include <cstdlib>
#include <string>
#include <sys/wait.h>

#include "golden.hpp"
#include "model/safetensors.hpp"

using namespace afg::ref;

namespace {

int run(const std::string& args) {
  const char* cli = std::getenv("AFG_CLI");
  REQUIRE_MESSAGE(cli != nullptr, "AFG_CLI is not set");
  const std::string cmd = std::string("\"") + cli + "\" " + args + " > /dev/null 2>&1";
  const int st = std::system(cmd.c_str());
  return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

}  // namespace

TEST_CASE("afg trace: golden_dpt ttt3r trace from the command line matches the golden file") {
  const std::string dir = afg::test::golden_dir("golden_dpt");
  const std::string out = "afg_cli_trace_ttt3r.safetensors";
  REQUIRE(run("trace --model " + dir + " --inputs " + dir + "/inputs.safetensors --rule ttt3r --out " + out) == 0);
  const auto mine = SafeTensors::open(out);
  const auto gold = SafeTensors::open(dir + "/trace_ttt3r.safetensors");
  int compared = 0;
  for (const auto& name : gold.names()) {
    if (!mine.contains(name) || gold.info(name).dtype != DType::F32) continue;
    const auto a = mine.f32(name), b = gold.f32(name);
    REQUIRE(a.shape == b.shape);
    const auto d = afg::test::compare(a.data, b.data, static_cast<std::size_t>(b.numel()));
    CHECK_MESSAGE(d.ok(1e-4), name << ": " << d.max_abs);
    ++compared;
  }
  CHECK(compared == 2 + 8 * 16);  // init.state, init.mem + 16 float tensors per frame (pos is I64)
  CHECK(mine.metadata().at("rule") == "ttt3r");
  std::remove(out.c_str());
}

TEST_CASE("afg trace: usage errors exit with 2, runtime errors with 1") {
  const std::string dir = afg::test::golden_dir("golden_linear");
  CHECK(run("trace --random nope --inputs x --out y") == 2);
  CHECK(run("trace --random tiny") == 2);  // --inputs and --out are required
  CHECK(run("trace --random tiny --inputs /nonexistent.safetensors --out y") == 1);
  CHECK(run("trace --random tiny --inputs " + dir + "/inputs.safetensors --out y --rule 'afg-pose:tau='") == 1);
  CHECK(run("trace --model /nonexistent --inputs " + dir + "/inputs.safetensors --out y") == 1);
}
