// Tests of the scene reader: unit parsing, the shipped scenes, includes, overrides,
// every validation rule (each message must name the key) and the particle CSV reader.
#include <cctype>
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <string>
#include <vector>

#include "runtime/scene.hpp"
#include "runtime/units.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
namespace u = units;

const fs::path kScenes = fs::path(DEMPACK_SOURCE_DIR) / "scenes";

// Message of the SceneError thrown by f ("" if none was thrown).
template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const SceneError& e) {
    return e.what();
  }
  return "";
}

std::string scene_error(const std::string& toml, const std::vector<std::string>& overrides = {}) {
  return error_of([&] { parse_scene(toml, "test.toml", overrides); });
}

// Minimal valid scene, extended by each test.
const std::string kMinimal = "[particles]\ncount = 10\n";

fs::path temp_dir(const std::string& name) {
  const fs::path dir = fs::path(testing::TempDir()) / ("dempack_scene_" + name);
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

void write_file(const fs::path& path, const std::string& text) {
  std::ofstream out(path);
  out << text;
}

#define EXPECT_HAS(message, part) EXPECT_NE((message).find(part), std::string::npos) << (message)

// ---------------------------------------------------------------- units

TEST(Units, ParsesValuesToSI) {
  EXPECT_EQ(u::parse_quantity("2 um", u::Length, "k"), 2e-6);
  EXPECT_EQ(u::parse_quantity("-10 uJ", u::Energy, "k"), -1e-5);
  EXPECT_EQ(u::parse_quantity("15 ms", u::Time, "k"), 0.015);
  EXPECT_EQ(u::parse_quantity("0.1 ms", u::Time, "k"), 1e-4);
  EXPECT_EQ(u::parse_quantity("1 us", u::Time, "k"), 1e-6);
  EXPECT_EQ(u::parse_quantity("1e11 N/m", u::Stiffness, "k"), 1e11);
  EXPECT_EQ(u::parse_quantity("9.81 m/s^2", u::Acceleration, "k"), 9.81);
  EXPECT_EQ(u::parse_quantity("5 kg/s", u::Damping, "k"), 5.0);
  EXPECT_EQ(u::parse_quantity("4 kg", u::Mass, "k"), 4.0);
  EXPECT_EQ(u::parse_quantity("1.27e12 kg/m^2", u::ArealDensity, "k"), 1.27e12);
  EXPECT_EQ(u::parse_quantity("0.1 m/s", u::Velocity, "k"), 0.1);
  EXPECT_DOUBLE_EQ(u::parse_quantity("30 deg", u::Angle, "k"), std::numbers::pi / 6);
  EXPECT_EQ(u::parse_quantity("100 rad/s", u::AngularVelocity, "k"), 100.0);
  EXPECT_EQ(u::parse_quantity("0.5", u::Angle, "k"), 0.5);
}

TEST(Units, PrefixesAndExpressions) {
  EXPECT_EQ(u::parse_quantity("3 mm", u::Length, "k"), 3e-3);
  EXPECT_EQ(u::parse_quantity("3 mg", u::Mass, "k"), 3e-6);
  EXPECT_EQ(u::parse_quantity("3 g", u::Mass, "k"), 3e-3);
  EXPECT_EQ(u::parse_quantity("2 km", u::Length, "k"), 2e3);
  EXPECT_EQ(u::parse_quantity("7 cm", u::Length, "k"), 7e-2);
  EXPECT_EQ(u::parse_quantity("5 nm", u::Length, "k"), 5e-9);
  EXPECT_EQ(u::parse_quantity("5 pJ", u::Energy, "k"), 5e-12);
  EXPECT_EQ(u::parse_quantity("5 fJ", u::Energy, "k"), 5e-15);
  EXPECT_EQ(u::parse_quantity("2 GN/m", u::Stiffness, "k"), 2e9);
  EXPECT_EQ(u::parse_quantity("2 MN/m", u::Stiffness, "k"), 2e6);
  EXPECT_EQ(u::parse_quantity("2 \xC2\xB5m", u::Length, "k"), 2e-6);  // micro sign
  EXPECT_EQ(u::parse_quantity("2 \xCE\xBCm", u::Length, "k"), 2e-6);  // Greek mu
  EXPECT_EQ(u::parse_quantity("2um", u::Length, "k"), 2e-6);
  EXPECT_EQ(u::parse_quantity("+2.5e-1 um", u::Length, "k"), 2.5e-7);
  EXPECT_EQ(u::parse_quantity(".5 m", u::Length, "k"), 0.5);
  EXPECT_EQ(u::parse_quantity("2 N*m", u::Energy, "k"), 2.0);
  EXPECT_EQ(u::parse_quantity("2 kg*m^2/s^2", u::Energy, "k"), 2.0);
  EXPECT_EQ(u::parse_quantity("2 m / s / s", u::Acceleration, "k"), 2.0);
  EXPECT_EQ(u::parse_quantity("2 m*s^-2", u::Acceleration, "k"), 2.0);
  EXPECT_EQ(u::parse_quantity("2 1/s", u::AngularVelocity, "k"), 2.0);
  EXPECT_EQ(u::parse_quantity("2 Hz", u::AngularVelocity, "k"), 2.0);
  EXPECT_EQ(u::parse_quantity("1 um^2", u::Dim{2, 0, 0}, "k"), 1e-12);
  EXPECT_EQ(u::parse_quantity("0 ms", u::Time, "k"), 0.0);
  EXPECT_DOUBLE_EQ(u::parse_quantity("180 deg/s", u::AngularVelocity, "k"), std::numbers::pi);
  const auto unit = u::parse_unit("kg/m^2", "k");
  EXPECT_EQ(unit.dim, u::ArealDensity);
}

TEST(Units, WrongDimensionNamesKeyTextAndExpectedUnit) {
  const auto msg = error_of([] { u::parse_quantity("1e11 m", u::Stiffness, "contact.kn"); });
  EXPECT_EQ(msg,
            "contact.kn = \"1e11 m\": unit 'm' has dimension length, expected a stiffness such as N/m");
  EXPECT_HAS(error_of([] { u::parse_quantity("2 rad", u::Length, "box.width"); }), "dimensionless");
  EXPECT_HAS(error_of([] { u::parse_quantity("2 N", u::Energy, "x"); }), "an energy such as uJ");
}

TEST(Units, Errors) {
  const auto err = [](const std::string& text, u::Dim d = u::Length) {
    return error_of([&] { u::parse_quantity(text, d, "box.width"); });
  };
  EXPECT_HAS(err("2"), "missing unit");
  EXPECT_HAS(err("2"), "box.width");
  EXPECT_HAS(err(""), "empty");
  EXPECT_HAS(err("um"), "expected a number");
  EXPECT_HAS(err("abc"), "expected a number");
  EXPECT_HAS(err("inf m"), "not finite");
  EXPECT_HAS(err("-inf m"), "not finite");
  EXPECT_HAS(err("nan m"), "not finite");
  EXPECT_HAS(err("1e999 m"), "range");
  EXPECT_HAS(err("2 min", u::Time), "unknown unit 'min'");
  EXPECT_HAS(err("2 furlong"), "unknown unit 'furlong'");
  EXPECT_HAS(err("2 Um"), "unknown unit 'Um'");
  EXPECT_HAS(err("2 m^"), "bad exponent");
  EXPECT_HAS(err("2 m^x"), "bad exponent");
  EXPECT_HAS(err("2 m/"), "ends with an operator");
  EXPECT_HAS(err("2 m m"), "expected '*' or '/'");
  EXPECT_HAS(err("2 m**2"), "unexpected '*'");
  EXPECT_HAS(err("2 m s"), "expected '*' or '/'");
}

TEST(Units, Describe) {
  EXPECT_EQ(u::describe(u::Length), "a length such as um");
  EXPECT_EQ(u::describe(u::Acceleration), "an acceleration such as m/s^2");
  EXPECT_EQ(u::dim_name(u::Dim{3, 1, 0}), "m^3 kg");
  EXPECT_EQ(u::si_unit(u::Damping), "kg/s");
  EXPECT_EQ(u::si_unit(u::Dim{3, 1, 0}), "m^3 kg");
}

// ---------------------------------------------------------------- shipped scenes

TEST(ShippedScenes, AllLoadExceptTheLiteralReading) {
  int loaded = 0;
  for (const auto& entry : fs::directory_iterator(kScenes)) {
    if (entry.path().extension() != ".toml") continue;
    const std::string path = entry.path().string();
    if (entry.path().stem() == "paper-literal") {
      const auto msg = error_of([&] { load_scene(path); });
      EXPECT_HAS(msg, "contact.gamma_n");
      EXPECT_HAS(msg, "overdamped");
      continue;
    }
    SceneConfig cfg;
    EXPECT_NO_THROW(cfg = load_scene(path)) << path << ": " << error_of([&] { load_scene(path); });
    EXPECT_EQ(cfg.name, entry.path().stem().string());
    EXPECT_EQ(cfg.source_path, path);
    ++loaded;
  }
  EXPECT_EQ(loaded, 17);
}

TEST(ShippedScenes, PaperValues) {
  const auto soft = load_scene((kScenes / "paper-mono-soft.toml").string());
  EXPECT_EQ(soft.count, 5000);
  EXPECT_EQ(soft.width, 300e-6);
  EXPECT_EQ(soft.height, 500e-6);
  EXPECT_TRUE(soft.monosized());
  EXPECT_EQ(soft.radius_min, 2e-6);
  EXPECT_EQ(soft.kn, 1e11);
  EXPECT_EQ(soft.kt, 5e8);
  EXPECT_EQ(soft.damping_input, DampingInput::Gamma);
  EXPECT_EQ(soft.gamma_n, 15.0);
  EXPECT_EQ(soft.gamma_t, 2.0);
  EXPECT_EQ(soft.gamma_b, 5.0);
  EXPECT_EQ(soft.mu_s, 0.5);
  EXPECT_EQ(soft.mu_d, 0.3);
  EXPECT_EQ(soft.dt, 1e-6);
  EXPECT_EQ(soft.duration, 15e-3);
  EXPECT_EQ(soft.epsilon_min, 0.0);
  EXPECT_EQ(soft.trajectory_interval, 1e-3);
  EXPECT_EQ(soft.observables_interval, 1e-4);
  EXPECT_DOUBLE_EQ(soft.mass_of(1e-6), 4.0);

  EXPECT_EQ(load_scene((kScenes / "paper-mono-hard.toml").string()).kn, 1e12);
  EXPECT_EQ(load_scene((kScenes / "paper-mono-r1-soft.toml").string()).radius_max, 1e-6);
  const auto poly = load_scene((kScenes / "paper-poly-hard-eps10.toml").string());
  EXPECT_EQ(poly.radius_min, 1e-6);
  EXPECT_EQ(poly.radius_max, 7e-6);
  EXPECT_EQ(poly.kn, 1e12);
  EXPECT_EQ(poly.epsilon_min, -1e-5);
  EXPECT_EQ(load_scene((kScenes / "paper-mono-soft-eps5.toml").string()).epsilon_min, -5e-6);

  // The literal reading loads once normal damping is off; its density is 100/pi.
  const auto literal = load_scene((kScenes / "paper-literal.toml").string(),
                                  {"effects.normal_damping=false"});
  EXPECT_DOUBLE_EQ(literal.areal_density, 100 / std::numbers::pi);
}

TEST(ShippedScenes, Demo) {
  const auto demo = load_scene((kScenes / "demo.toml").string());
  EXPECT_EQ(demo.count, 1000);
  EXPECT_EQ(demo.radius_min, 1e-6);
  EXPECT_EQ(demo.radius_max, 3e-6);
  EXPECT_EQ(demo.width, 150e-6);
  EXPECT_EQ(demo.height, 250e-6);
  EXPECT_EQ(demo.damping_input, DampingInput::Restitution);
  EXPECT_EQ(demo.restitution, 0.5);
  EXPECT_EQ(demo.epsilon_min, -5e-6);
  EXPECT_EQ(demo.stop, StopRule::Settled);
  EXPECT_GT(demo.settle_fraction, 0.0);
  EXPECT_LT(demo.settle_fraction, 1.0);
  EXPECT_EQ(demo.settle_max_time, 0.1);
  EXPECT_EQ(demo.trajectory_interval, 2e-3);
  EXPECT_DOUBLE_EQ(demo.mass_of(1e-6), 4.0);
}

// ---------------------------------------------------------------- defaults, full schema

TEST(Scene, DefaultsAndName) {
  const auto cfg = parse_scene(kMinimal, "dir/my-scene.toml");
  const SceneConfig def;
  EXPECT_EQ(cfg.name, "my-scene");
  EXPECT_EQ(cfg.source_path, "");
  EXPECT_EQ(cfg.count, 10);
  EXPECT_EQ(cfg.width, def.width);
  EXPECT_EQ(cfg.kn, def.kn);
  EXPECT_EQ(cfg.areal_density, def.areal_density);
  EXPECT_EQ(cfg.stop, StopRule::Duration);
  EXPECT_EQ(parse_scene("name = \"custom\"\n" + kMinimal, "x.toml").name, "custom");
}

TEST(Scene, EveryKey) {
  const auto cfg = parse_scene(R"(
name = "all"
[box]
width = "100 um"
height = "200 um"
walls = { left = false, right = true, bottom = true, top = false }
[particles]
count = 20
radius_min = "1 um"
radius_max = "2 um"
areal_density = "1e12 kg/m^2"
seed = 42
max_attempts = 1000
[contact]
kn = "2e11 N/m"
kt = "1e8 N/m"
gamma_n = "1 kg/s"
gamma_t = "3 kg/s"
mu_s = 1
mu_d = 0.25
[attraction]
epsilon_min = "-2 uJ"
cutoff_factor = 2.5
shifted_force = true
[field]
gravity = "-1 m/s^2"
gamma_b = "0 kg/s"
[effects]
gravity = false
normal_damping = false
friction = false
rotation = false
attraction = false
background_friction = false
[run]
dt = "0.5 us"
duration = "3 ms"
stop = "settled"
settle_fraction = 0.05
settle_max_time = "50 ms"
settle_check_interval = "0.2 ms"
[output]
trajectory_interval = "0 ms"
observables_interval = "0 s"
[neighbor]
skin = "0.5 um"
sort_every = 3
[analysis]
inner_margin = "10 um"
)",
                               "t.toml");
  EXPECT_EQ(cfg.name, "all");
  EXPECT_EQ(cfg.width, 100e-6);
  EXPECT_EQ(cfg.height, 200e-6);
  EXPECT_FALSE(cfg.walls.left);
  EXPECT_TRUE(cfg.walls.right);
  EXPECT_FALSE(cfg.walls.top);
  EXPECT_EQ(cfg.count, 20);
  EXPECT_EQ(cfg.radius_min, 1e-6);
  EXPECT_EQ(cfg.radius_max, 2e-6);
  EXPECT_FALSE(cfg.monosized());
  EXPECT_EQ(cfg.areal_density, 1e12);
  EXPECT_EQ(cfg.seed, 42u);
  EXPECT_EQ(cfg.max_attempts, 1000);
  EXPECT_EQ(cfg.kn, 2e11);
  EXPECT_EQ(cfg.kt, 1e8);
  EXPECT_EQ(cfg.gamma_n, 1.0);
  EXPECT_EQ(cfg.gamma_t, 3.0);
  EXPECT_EQ(cfg.mu_s, 1.0);
  EXPECT_EQ(cfg.mu_d, 0.25);
  EXPECT_EQ(cfg.epsilon_min, -2e-6);
  EXPECT_EQ(cfg.cutoff_factor, 2.5);
  EXPECT_TRUE(cfg.shifted_force);
  EXPECT_EQ(cfg.gravity, -1.0);
  EXPECT_EQ(cfg.gamma_b, 0.0);
  EXPECT_FALSE(cfg.effects.gravity);
  EXPECT_FALSE(cfg.effects.normal_damping);
  EXPECT_FALSE(cfg.effects.friction);
  EXPECT_FALSE(cfg.effects.rotation);
  EXPECT_FALSE(cfg.effects.attraction);
  EXPECT_FALSE(cfg.effects.background_friction);
  EXPECT_EQ(cfg.dt, 0.5e-6);
  EXPECT_EQ(cfg.duration, 3e-3);
  EXPECT_EQ(cfg.stop, StopRule::Settled);
  EXPECT_EQ(cfg.settle_fraction, 0.05);
  EXPECT_EQ(cfg.settle_max_time, 0.05);
  EXPECT_EQ(cfg.settle_check_interval, 2e-4);
  EXPECT_EQ(cfg.trajectory_interval, 0.0);
  EXPECT_EQ(cfg.observables_interval, 0.0);
  EXPECT_EQ(cfg.skin, 0.5e-6);
  EXPECT_EQ(cfg.sort_every, 3);
  EXPECT_EQ(cfg.inner_margin, 10e-6);
}

TEST(Scene, MassScaleEqualsArealDensity) {
  const auto a = parse_scene(kMinimal + "mass_scale = \"4 kg\"\n", "a.toml");
  const auto b = parse_scene(kMinimal + "areal_density = \"1.2732395447351628e12 kg/m^2\"\n", "b.toml");
  EXPECT_DOUBLE_EQ(a.areal_density, b.areal_density);
  EXPECT_DOUBLE_EQ(a.mass_of(1e-6), 4.0);
  EXPECT_DOUBLE_EQ(b.mass_of(2e-6), 16.0);
  const auto c = parse_scene(kMinimal + "mass_scale = \"25000 g\"\n", "c.toml");
  EXPECT_DOUBLE_EQ(c.mass_of(1e-6), 25.0);
}

TEST(Scene, IntegersAcceptedForFloats) {
  const auto cfg = parse_scene(kMinimal + "[contact]\nmu_s = 1\nmu_d = 0\nrestitution = 1\n", "t.toml");
  EXPECT_EQ(cfg.mu_s, 1.0);
  EXPECT_EQ(cfg.mu_d, 0.0);
  EXPECT_EQ(cfg.restitution, 1.0);
}

// ---------------------------------------------------------------- overrides

TEST(Overrides, Apply) {
  const auto cfg = parse_scene(kMinimal, "t.toml",
                               {"contact.kn=1e12 N/m", "run.stop=settled", "particles.count=500",
                                "attraction.epsilon_min=\"-5 uJ\"", "box.walls.top=false",
                                " contact.mu_s = 0.8 ", "box.walls={left=false}", "name=over"});
  EXPECT_EQ(cfg.kn, 1e12);
  EXPECT_EQ(cfg.stop, StopRule::Settled);
  EXPECT_EQ(cfg.count, 500);
  EXPECT_EQ(cfg.epsilon_min, -5e-6);
  EXPECT_FALSE(cfg.walls.top);
  EXPECT_FALSE(cfg.walls.left);
  EXPECT_TRUE(cfg.walls.right);
  EXPECT_EQ(cfg.mu_s, 0.8);
  EXPECT_EQ(cfg.name, "over");
}

TEST(Overrides, LaterOverrideWinsAndReplacesAlternatives) {
  const auto cfg = parse_scene(kMinimal + "[contact]\ngamma_n = \"1 kg/s\"\n", "t.toml",
                               {"contact.kn=2e11 N/m", "contact.kn=3e11 N/m", "contact.restitution=0.7"});
  EXPECT_EQ(cfg.kn, 3e11);
  EXPECT_EQ(cfg.damping_input, DampingInput::Restitution);
  EXPECT_EQ(cfg.restitution, 0.7);
  const auto poly = load_scene((kScenes / "paper-mono-soft.toml").string(),
                               {"particles.radius_min=1 um", "particles.radius_max=3 um"});
  EXPECT_EQ(poly.radius_min, 1e-6);
  EXPECT_EQ(poly.radius_max, 3e-6);
}

TEST(Overrides, Errors) {
  auto msg = scene_error(kMinimal, {"contact.kn"});
  EXPECT_HAS(msg, "contact.kn");
  EXPECT_HAS(msg, "key=value");
  msg = scene_error(kMinimal, {"contact..kn=1"});
  EXPECT_HAS(msg, "contact..kn");
  msg = scene_error(kMinimal, {"contact.kappa_n=1e11 N/m"});
  EXPECT_HAS(msg, "unknown key 'contact.kappa_n' (did you mean 'contact.kn'?)");
  EXPECT_HAS(msg, "override 'contact.kappa_n=1e11 N/m'");
  msg = scene_error(kMinimal, {"contact.kn=1e11 m"});
  EXPECT_HAS(msg, "override 'contact.kn=1e11 m'");
  EXPECT_HAS(msg, "expected a stiffness such as N/m");
  msg = scene_error(kMinimal, {"particles.count=many"});
  EXPECT_HAS(msg, "particles.count = \"many\": expected an integer");
  msg = scene_error(kMinimal + "[contact]\nkn = \"1 N/m\"\n", {"contact.kn.x=1"});
  EXPECT_HAS(msg, "'contact.kn' is not a table");
  msg = scene_error(kMinimal, {"include=x.toml"});
  EXPECT_HAS(msg, "include");
}

// ---------------------------------------------------------------- includes

TEST(Includes, DeepMerge) {
  const auto dir = temp_dir("include");
  write_file(dir / "base.toml",
             "name = \"base\"\n[box]\nwidth = \"100 um\"\nheight = \"100 um\"\n"
             "walls = { left = false, top = false }\n"
             "[particles]\ncount = 10\nradius = \"2 um\"\n[contact]\nkn = \"2e11 N/m\"\nkt = \"1e8 N/m\"\n");
  fs::create_directories(dir / "sub");
  write_file(dir / "sub" / "mid.toml",
             "include = \"../base.toml\"\n[contact]\nkt = \"2e8 N/m\"\n[box.walls]\ntop = true\n");
  write_file(dir / "sub" / "top.toml",
             "include = \"mid.toml\"\n[particles]\nradius_min = \"1 um\"\nradius_max = \"3 um\"\n");
  const auto cfg = load_scene((dir / "sub" / "top.toml").string());
  EXPECT_EQ(cfg.name, "top");  // name is not inherited
  EXPECT_EQ(cfg.width, 100e-6);
  EXPECT_FALSE(cfg.walls.left);
  EXPECT_TRUE(cfg.walls.top);
  EXPECT_TRUE(cfg.walls.right);
  EXPECT_EQ(cfg.count, 10);
  EXPECT_EQ(cfg.radius_min, 1e-6);  // radius_min/max replace the inherited radius
  EXPECT_EQ(cfg.radius_max, 3e-6);
  EXPECT_EQ(cfg.kn, 2e11);
  EXPECT_EQ(cfg.kt, 2e8);
  EXPECT_EQ(load_scene((dir / "base.toml").string()).name, "base");

  // parse_scene resolves includes relative to the origin's directory.
  const auto text = parse_scene("include = \"base.toml\"\n", (dir / "inline.toml").string());
  EXPECT_EQ(text.kn, 2e11);
}

TEST(Includes, Errors) {
  const auto dir = temp_dir("include_errors");
  write_file(dir / "a.toml", "include = \"b.toml\"\n");
  write_file(dir / "b.toml", "include = \"a.toml\"\n");
  auto msg = error_of([&] { load_scene((dir / "a.toml").string()); });
  EXPECT_HAS(msg, "include cycle");
  EXPECT_HAS(msg, "a.toml -> b.toml -> a.toml");

  write_file(dir / "self.toml", "include = \"self.toml\"\n");
  EXPECT_HAS(error_of([&] { load_scene((dir / "self.toml").string()); }), "include cycle");

  write_file(dir / "missing.toml", "include = \"nope.toml\"\n");
  msg = error_of([&] { load_scene((dir / "missing.toml").string()); });
  EXPECT_HAS(msg, "missing.toml:1: include = \"nope.toml\"");
  EXPECT_HAS(msg, "not found");

  write_file(dir / "typo_base.toml", "[particles]\ncount = 5\nradius = \"1 um\"\n[contact]\nkappa = 1\n");
  write_file(dir / "typo.toml", "include = \"typo_base.toml\"\n");
  msg = error_of([&] { load_scene((dir / "typo.toml").string()); });
  EXPECT_HAS(msg, "typo_base.toml:5 (included by " + (dir / "typo.toml").string() +
                      "): unknown key 'contact.kappa'");

  write_file(dir / "syntax.toml", "[box\n");
  msg = error_of([&] { load_scene((dir / "syntax.toml").string()); });
  EXPECT_HAS(msg, "syntax.toml");
  EXPECT_HAS(msg, "syntax error");

  EXPECT_HAS(error_of([&] { load_scene((dir / "absent.toml").string()); }), "not found");
  EXPECT_HAS(scene_error("include = 3\n"), "include = 3");
}

TEST(Includes, SameLayerAlternativesConflict) {
  const auto dir = temp_dir("include_alt");
  write_file(dir / "base.toml", "[particles]\ncount = 10\n[contact]\ngamma_n = \"1 kg/s\"\n");
  write_file(dir / "child.toml", "include = \"base.toml\"\n[contact]\nrestitution = 0.8\n");
  const auto cfg = load_scene((dir / "child.toml").string());
  EXPECT_EQ(cfg.damping_input, DampingInput::Restitution);
  EXPECT_EQ(cfg.restitution, 0.8);
}

// ---------------------------------------------------------------- validation

TEST(Validation, UnknownKeysSuggestNearest) {
  auto msg = scene_error(kMinimal + "[contact]\nkappa_n = \"1e11 N/m\"\n");
  EXPECT_HAS(msg, "test.toml:4: unknown key 'contact.kappa_n' (did you mean 'contact.kn'?)");
  msg = scene_error(kMinimal + "[contcat]\nkn = \"1e11 N/m\"\n");
  EXPECT_HAS(msg, "unknown table 'contcat' (did you mean 'contact'?)");
  msg = scene_error(kMinimal + "[contact]\ngravity = \"9.81 m/s^2\"\n");
  EXPECT_HAS(msg, "did you mean 'field.gravity'?");
  msg = scene_error(kMinimal + "[run]\nstpo = \"settled\"\n");
  EXPECT_HAS(msg, "did you mean 'run.stop'?");
  msg = scene_error("[particles]\ncont = 10\n");
  EXPECT_HAS(msg, "did you mean 'particles.count'?");
  msg = scene_error(kMinimal + "[box.walls]\nceiling = false\n");
  EXPECT_HAS(msg, "unknown key 'box.walls.ceiling'");
  msg = scene_error("[[particles.list]]\nx = \"5 um\"\ny = \"5 um\"\nr = \"1 um\"\nvz = \"0 m/s\"\n");
  EXPECT_HAS(msg, "unknown key 'particles.list[0].vz' (did you mean 'particles.list[0].vx'?)");
}

TEST(Validation, WrongTypes) {
  auto msg = scene_error(kMinimal + "[contact]\nkn = 1e11\n");
  EXPECT_HAS(msg, "contact.kn = 1e11: missing unit");
  msg = scene_error(kMinimal + "[contact]\nmu_s = \"0.5\"\n");
  EXPECT_HAS(msg, "contact.mu_s");
  EXPECT_HAS(msg, "not a string");
  msg = scene_error(kMinimal + "[effects]\ngravity = \"yes\"\n");
  EXPECT_HAS(msg, "effects.gravity = \"yes\": expected true or false");
  msg = scene_error("[particles]\ncount = 10.5\n");
  EXPECT_HAS(msg, "particles.count = 10.5: expected an integer");
  msg = scene_error(kMinimal + "box = 3\n");
  EXPECT_HAS(msg, "box");
  msg = scene_error(kMinimal + "[run]\nstop = \"forever\"\n");
  EXPECT_HAS(msg, "run.stop = \"forever\"");
  msg = scene_error(kMinimal + "[contact]\nkn = \"1e11 kg\"\n");
  EXPECT_HAS(msg, "test.toml:4: contact.kn = \"1e11 kg\": unit 'kg' has dimension mass");
  msg = scene_error(kMinimal + "[attraction]\ncutoff_factor = inf\n");
  EXPECT_HAS(msg, "attraction.cutoff_factor = inf: must be finite");
  msg = scene_error(kMinimal + "[field]\ngravity = \"nan m/s^2\"\n");
  EXPECT_HAS(msg, "field.gravity");
  EXPECT_HAS(msg, "not finite");
  msg = scene_error("name = 3\n" + kMinimal);
  EXPECT_HAS(msg, "name = 3: expected a string");
  msg = scene_error("[particles]\n");
  EXPECT_HAS(msg, "particles.count is missing");
}

// Found with the scene fuzz target (tests/fuzz/fuzz_scene.cpp, fed a deeply nested input):
// nesting a few thousand levels deep overflowed the stack in toml11's recursive parser and
// in the tree's destructor (SIGSEGV instead of exit 2). Deep input is now refused before
// parsing; brackets and dots inside strings and comments do not count.
TEST(Validation, DeepNestingIsRefusedNotACrash) {
  auto msg = scene_error(kMinimal + "x = " + std::string(100000, '[') + std::string(100000, ']') + "\n");
  EXPECT_HAS(msg, "test.toml:3: arrays or inline tables nested deeper than 64 levels");
  std::string inline_tables = "x = ";
  for (int i = 0; i < 5000; ++i) inline_tables += "{a = ";
  msg = scene_error(kMinimal + inline_tables + "1" + std::string(5000, '}') + "\n");
  EXPECT_HAS(msg, "nested deeper than 64 levels");
  std::string key = "a";
  for (int i = 0; i < 100000; ++i) key += ".a";
  msg = scene_error(kMinimal + key + " = 1\n");
  EXPECT_HAS(msg, "test.toml:3: keys nested deeper than 64 levels");
  msg = scene_error(kMinimal + "[" + key + "]\n");
  EXPECT_HAS(msg, "keys nested deeper than 64 levels");
  msg = scene_error(kMinimal, {key + "=1"});
  EXPECT_HAS(msg, "the key has more than 64 parts");
  msg = scene_error(kMinimal, {"name=" + std::string(100000, '[')});
  EXPECT_EQ(msg, "") << "a bare override value is a string";
  // Strings and comments may hold any brackets and dots.
  const std::string brackets(200, '[');
  const std::string ok = "name = \"" + brackets + "\\\" " + std::string(200, '.') + "\"  # " + brackets + "\n" +
                         "include_not = '''" + brackets + "'''''\n" + kMinimal;
  msg = scene_error(ok);
  EXPECT_HAS(msg, "unknown key 'include_not'") << "the nesting check must skip strings and comments";
  EXPECT_NO_THROW(parse_scene("name = \"\"\"a\n" + brackets + "\"\"\"\"\"\n" + kMinimal, "t.toml"));
}

// Found by fuzzing (tests/fuzz/fuzz_scene.cpp): toml11 read past its buffer on a literal
// string holding a lone UTF-8 lead byte and then threw std::length_error (exit 1, not 2).
TEST(Validation, InvalidUtf8IsRefusedBeforeParsing) {
  auto msg = scene_error("'\xd2'");
  EXPECT_HAS(msg, "test.toml:1: not valid UTF-8 (byte 0xd2)");
  msg = scene_error(kMinimal + "name = 'a\xd2'\n");
  EXPECT_HAS(msg, "test.toml:3: not valid UTF-8 (byte 0xd2)");
  for (const char* bad : {"\xc0\xaf", "\xed\xa0\x80", "\xf4\x90\x80\x80", "\xff", "\xe2\x82"})
    EXPECT_HAS(scene_error(kMinimal + "# " + bad + "\n"), "not valid UTF-8") << bad;
  msg = scene_error(kMinimal, {"name=\xd2"});
  EXPECT_HAS(msg, "not valid UTF-8");
  // Valid multi-byte text is fine: the micro sign in units, text in comments and names.
  const auto cfg = parse_scene("name = \"s\xc3\xa9" "ance \xe2\x9c\x93 \xf0\x9f\x99\x82\"  # \xc2\xb5\n" + kMinimal +
                               "radius = \"2 \xc2\xb5m\"\n", "t.toml");
  EXPECT_EQ(cfg.radius_min, 2e-6);
}

struct RangeCase {
  std::string toml;  // appended to kMinimal-like scene
  std::string key;
};

void PrintTo(const RangeCase& c, std::ostream* os) { *os << c.key; }

class RangeValidation : public testing::TestWithParam<RangeCase> {};

TEST_P(RangeValidation, MessageNamesKey) {
  const auto msg = scene_error(GetParam().toml);
  ASSERT_FALSE(msg.empty()) << "no error for:\n" << GetParam().toml;
  EXPECT_HAS(msg, GetParam().key);
  EXPECT_HAS(msg, "test.toml");
}

const std::string P = "[particles]\ncount = 10\n";

INSTANTIATE_TEST_SUITE_P(
    Scene, RangeValidation,
    testing::Values(
        RangeCase{P + "[box]\nwidth = \"0 um\"\n", "box.width = \"0 um\": must be > 0"},
        RangeCase{P + "[box]\nheight = \"-5 um\"\n", "box.height"},
        RangeCase{"[particles]\ncount = 0\n", "particles.count = 0: must be an integer >= 1"},
        RangeCase{P + "radius = \"0 um\"\n", "particles.radius"},
        RangeCase{P + "radius = \"2 um\"\nradius_min = \"1 um\"\nradius_max = \"2 um\"\n",
                  "particles.radius_min"},
        RangeCase{P + "radius_min = \"1 um\"\n", "must be given together"},
        RangeCase{P + "radius_min = \"-1 um\"\nradius_max = \"2 um\"\n", "particles.radius_min"},
        RangeCase{P + "radius_min = \"3 um\"\nradius_max = \"2 um\"\n",
                  "particles.radius_min = \"3 um\": must be <= particles.radius_max"},
        RangeCase{P + "areal_density = \"0 kg/m^2\"\n", "particles.areal_density"},
        RangeCase{P + "mass_scale = \"-1 kg\"\n", "particles.mass_scale"},
        RangeCase{P + "mass_scale = \"1 kg\"\nareal_density = \"1 kg/m^2\"\n", "not both"},
        RangeCase{P + "seed = -1\n", "particles.seed"},
        RangeCase{P + "max_attempts = 0\n", "particles.max_attempts"},
        RangeCase{P + "[contact]\nkn = \"0 N/m\"\n", "contact.kn"},
        RangeCase{P + "[box]\nwidth = \"1 um\"\n[neighbor]\nskin = \"-1 um\"\n", "neighbor.skin"},
        RangeCase{P + "[contact]\nkt = \"-1 N/m\"\n", "contact.kt"},
        RangeCase{P + "[contact]\ngamma_n = \"-1 kg/s\"\n", "contact.gamma_n"},
        RangeCase{P + "[contact]\nrestitution = 0\n", "contact.restitution = 0: must be in (0, 1]"},
        RangeCase{P + "[contact]\nrestitution = 1.5\n", "contact.restitution"},
        RangeCase{P + "[contact]\nrestitution = 0.5\ngamma_n = \"1 kg/s\"\n", "not both"},
        RangeCase{P + "[contact]\ngamma_t = \"-1 kg/s\"\n", "contact.gamma_t"},
        RangeCase{P + "[contact]\nmu_s = -0.1\n", "contact.mu_s"},
        RangeCase{P + "[contact]\nmu_d = -0.1\n", "contact.mu_d"},
        RangeCase{P + "[contact]\nmu_s = 0.2\n", "contact.mu_d = 0.3 (default)"},
        RangeCase{P + "[attraction]\nepsilon_min = \"5 uJ\"\n", "attraction.epsilon_min"},
        RangeCase{P + "[attraction]\ncutoff_factor = 1\n", "attraction.cutoff_factor"},
        RangeCase{P + "[field]\ngamma_b = \"-1 kg/s\"\n", "field.gamma_b"},
        RangeCase{P + "[run]\ndt = \"0 us\"\n", "run.dt"},
        RangeCase{P + "[run]\nduration = \"0 ms\"\n", "run.duration"},
        RangeCase{P + "[run]\nsettle_fraction = 1\n", "run.settle_fraction"},
        RangeCase{P + "[run]\nsettle_fraction = 0\n", "run.settle_fraction"},
        RangeCase{P + "[run]\nsettle_max_time = \"0 ms\"\n", "run.settle_max_time"},
        RangeCase{P + "[run]\nsettle_check_interval = \"-1 ms\"\n", "run.settle_check_interval"},
        RangeCase{P + "[output]\ntrajectory_interval = \"-1 ms\"\n", "output.trajectory_interval"},
        RangeCase{P + "[output]\nobservables_interval = \"-1 ms\"\n", "output.observables_interval"},
        RangeCase{P + "[neighbor]\nskin = \"-1 um\"\n", "neighbor.skin"},
        RangeCase{P + "[neighbor]\nsort_every = 0\n", "neighbor.sort_every"},
        RangeCase{P + "[analysis]\ninner_margin = \"-1 um\"\n", "analysis.inner_margin"},
        RangeCase{P + "[run]\nmax_overlap_fraction = 0.5\n", "run.max_overlap_fraction"}),
    // Readable test names: the index and the key the message must name.
    [](const testing::TestParamInfo<RangeCase>& info) {
      std::string name = std::to_string(info.index) + "_";
      for (char c : info.param.key.substr(0, info.param.key.find(' '))) name += std::isalnum(static_cast<unsigned char>(c)) ? c : '_';
      return name;
    });

TEST(Validation, BoxTooSmall) {
  // 10000 disks of 2 um need 125664 um^2, the 300 x 400 um box allows 108828 um^2.
  auto msg = scene_error("[box]\nheight = \"400 um\"\n[particles]\ncount = 10000\nradius = \"2 um\"\n");
  EXPECT_HAS(msg, "test.toml:4: particles.count = 10000: the box is too small");
  EXPECT_HAS(msg, "125664 um^2");
  EXPECT_HAS(msg, "108828 um^2");
  msg = scene_error("[box]\nwidth = \"10 um\"\n[particles]\ncount = 1\nradius = \"6 um\"\n");
  EXPECT_HAS(msg, "particles.radius = \"6 um\": a disk of diameter 12 um does not fit in the 10 um x 500 um box");
  msg = scene_error("[box]\nheight = \"10 um\"\n[particles]\ncount = 1\n"
                    "radius_min = \"1 um\"\nradius_max = \"6 um\"\n");
  EXPECT_HAS(msg, "particles.radius_max");
}

TEST(Validation, Overdamped) {
  // m(1 um) = 1e-10 kg, m_eff = 5e-11 kg: critical gamma_n = 2 sqrt(5e-11 * 1e11) = 4.472 kg/s.
  const std::string scene = "[particles]\ncount = 10\nradius = \"1 um\"\n"
                            "areal_density = \"31.830988618379067 kg/m^2\"\n";
  auto msg = scene_error(scene);
  EXPECT_HAS(msg, "test.toml: contact.gamma_n = 15 kg/s (default): overdamped");
  EXPECT_HAS(msg, "zeta = gamma_n / (2 sqrt(m_eff k_n)) = 3.354");
  EXPECT_HAS(msg, "gamma_n < 4.472 kg/s");
  msg = scene_error(scene + "[contact]\ngamma_n = \"5 kg/s\"\n");
  EXPECT_HAS(msg, "contact.gamma_n = \"5 kg/s\"");
  EXPECT_NO_THROW(parse_scene(scene + "[contact]\ngamma_n = \"4 kg/s\"\n", "t.toml"));
  EXPECT_NO_THROW(parse_scene(scene + "[effects]\nnormal_damping = false\n", "t.toml"));
  EXPECT_NO_THROW(parse_scene(scene + "[contact]\nrestitution = 0.5\n", "t.toml"));
}

// ---------------------------------------------------------------- explicit particles

TEST(ExplicitParticles, InlineList) {
  const auto cfg = parse_scene(R"(
[particles]
count = 2
[[particles.list]]
x = "10 um"
y = "20 um"
r = "2 um"
vx = "0.1 m/s"
vy = "-0.2 m/s"
theta = "90 deg"
omega = "100 rad/s"
[[particles.list]]
x = "30 um"
y = "20 um"
r = "3 um"
theta = 0.5
)",
                               "t.toml");
  ASSERT_EQ(cfg.explicit_particles.size(), 2u);
  EXPECT_EQ(cfg.count, 2);
  EXPECT_EQ(cfg.radius_min, 2e-6);
  EXPECT_EQ(cfg.radius_max, 3e-6);
  const auto& p = cfg.explicit_particles[0];
  EXPECT_EQ(p.x, 10e-6);
  EXPECT_EQ(p.y, 20e-6);
  EXPECT_EQ(p.r, 2e-6);
  EXPECT_EQ(p.vx, 0.1);
  EXPECT_EQ(p.vy, -0.2);
  EXPECT_DOUBLE_EQ(p.theta, std::numbers::pi / 2);
  EXPECT_EQ(p.omega, 100.0);
  EXPECT_EQ(cfg.explicit_particles[1].vx, 0.0);
  EXPECT_EQ(cfg.explicit_particles[1].theta, 0.5);
}

TEST(ExplicitParticles, ListErrors) {
  const std::string one = "[[particles.list]]\nx = \"10 um\"\ny = \"20 um\"\nr = \"2 um\"\n";
  const std::string out = "[[particles.list]]\nx = \"1 um\"\ny = \"20 um\"\nr = \"2 um\"\n";
  auto msg = scene_error(one + out);
  EXPECT_HAS(msg, "test.toml:5: particles.list[1]: disk at");
  EXPECT_HAS(msg, "not fully inside");
  msg = scene_error("[[particles.list]]\nx = \"10 um\"\ny = \"20 um\"\n");
  EXPECT_HAS(msg, "particles.list[0]: missing required key 'r'");
  msg = scene_error("[[particles.list]]\nx = \"10 um\"\ny = \"20 um\"\nr = \"0 um\"\n");
  EXPECT_HAS(msg, "particles.list[0]: r = 0: must be > 0");
  msg = scene_error("[[particles.list]]\nx = \"10 um\"\ny = 20\nr = \"1 um\"\n");
  EXPECT_HAS(msg, "particles.list[0].y = 20: missing unit");
  msg = scene_error("[particles]\ncount = 3\n" + one);
  EXPECT_HAS(msg, "particles.count = 3: differs from the 1 particles");
  msg = scene_error("[particles]\nradius = \"2 um\"\n" + one);
  EXPECT_HAS(msg, "particles.radius");
  EXPECT_HAS(msg, "cannot be combined");
  msg = scene_error("[particles]\ncsv = \"x.csv\"\n" + one);
  EXPECT_HAS(msg, "not both");
  EXPECT_NO_THROW(parse_scene("[particles]\ncount = 1\n" + one, "t.toml"));
}

TEST(ExplicitParticles, Csv) {
  const auto dir = temp_dir("csv");
  write_file(dir / "state.csv",
             "# initial state\n"
             "r, y ,x,omega\n"
             "\n"
             "2e-6,2e-5,1e-5,3\r\n"
             "# comment\n"
             "3e-6,4e-5,5e-5,-1.5e0\n");
  const auto rows = read_particle_csv((dir / "state.csv").string());
  ASSERT_EQ(rows.size(), 2u);
  EXPECT_EQ(rows[0].x, 1e-5);
  EXPECT_EQ(rows[0].y, 2e-5);
  EXPECT_EQ(rows[0].r, 2e-6);
  EXPECT_EQ(rows[0].omega, 3.0);
  EXPECT_EQ(rows[0].vx, 0.0);
  EXPECT_EQ(rows[1].omega, -1.5);

  write_file(dir / "scene.toml", "[particles]\ncsv = \"state.csv\"\n");
  const auto cfg = load_scene((dir / "scene.toml").string());
  EXPECT_EQ(cfg.count, 2);
  EXPECT_EQ(cfg.explicit_particles.size(), 2u);
  EXPECT_EQ(cfg.radius_min, 2e-6);
  EXPECT_EQ(cfg.radius_max, 3e-6);

  // An explicit csv replaces the count and radii inherited from an included scene.
  write_file(dir / "derived.toml",
             "include = \"" + (kScenes / "paper-mono-soft.toml").string() +
                 "\"\n[particles]\ncsv = \"state.csv\"\n");
  const auto derived = load_scene((dir / "derived.toml").string());
  EXPECT_EQ(derived.count, 2);
  EXPECT_EQ(derived.kn, 1e11);
}

TEST(ExplicitParticles, CsvErrors) {
  const auto dir = temp_dir("csv_errors");
  const auto csv_error = [&](const std::string& text) {
    write_file(dir / "bad.csv", text);
    return error_of([&] { read_particle_csv((dir / "bad.csv").string()); });
  };
  const std::string file = (dir / "bad.csv").string();
  auto msg = csv_error("x,y,r\n1,2,3\n1,2\n");
  EXPECT_HAS(msg, file + ":3: expected 3 fields, found 2");
  msg = csv_error("x,y,r\n1,abc,3\n");
  EXPECT_HAS(msg, file + ":2: column 'y': 'abc' is not a number");
  msg = csv_error("x,y,r\n1,2um,3\n");
  EXPECT_HAS(msg, "'2um' is not a number");
  msg = csv_error("x,y,r\n1,inf,3\n");
  EXPECT_HAS(msg, "not finite");
  msg = csv_error("x,y,z\n");
  EXPECT_HAS(msg, file + ":1: unknown column 'z'");
  msg = csv_error("x,y,radius\n");
  EXPECT_HAS(msg, "did you mean");
  msg = csv_error("x,y\n");
  EXPECT_HAS(msg, "required column 'r'");
  msg = csv_error("x,y,r,x\n");
  EXPECT_HAS(msg, "appears twice");
  msg = csv_error("x,y,r\n1,2,-3\n");
  EXPECT_HAS(msg, file + ":2: r = -3: must be > 0");
  msg = csv_error("# nothing\n");
  EXPECT_HAS(msg, "no header");
  msg = error_of([&] { read_particle_csv((dir / "absent.csv").string()); });
  EXPECT_HAS(msg, "absent.csv");
  EXPECT_HAS(msg, "not found");

  // Scene level: errors name the scene key and the CSV line.
  write_file(dir / "outside.csv", "x,y,r\n1e-5,1e-5,1e-6\n1e-5,1e-5,2e-5\n");
  write_file(dir / "outside.toml", "[particles]\ncsv = \"outside.csv\"\n");
  msg = error_of([&] { load_scene((dir / "outside.toml").string()); });
  EXPECT_HAS(msg, "outside.csv:3: disk at");
  EXPECT_HAS(msg, "not fully inside");
  write_file(dir / "missing.toml", "[particles]\ncsv = \"gone.csv\"\n");
  msg = error_of([&] { load_scene((dir / "missing.toml").string()); });
  EXPECT_HAS(msg, "missing.toml:2: particles.csv = \"gone.csv\"");
  EXPECT_HAS(msg, "not found");
  write_file(dir / "empty.csv", "x,y,r\n");
  write_file(dir / "empty.toml", "[particles]\ncsv = \"empty.csv\"\n");
  EXPECT_HAS(error_of([&] { load_scene((dir / "empty.toml").string()); }), "lists no particles");
}

}  // namespace
}  // namespace dempack
