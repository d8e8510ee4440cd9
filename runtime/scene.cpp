// Scene reader: TOML -> validated SceneConfig (SI units).
//
// Pipeline: parse the file with toml11 (tables kept in std::map for deterministic
// order), resolve `include` recursively (the included file is the base, this file is
// deep-merged over it), merge the `key=value` overrides the same way, then check the
// tree against a static schema (unknown keys -> nearest-key suggestion), convert each
// value (units.hpp for dimensional keys), check ranges and finally the cross-checks
// (box capacity, overdamped contacts, explicit particles inside the box).
//
// Merge rules: tables merge key by key, everything else (including [[particles.list]])
// is replaced. A layer that sets one of a set of alternatives drops the others from the
// layers below it (restitution replaces an inherited gamma_n, a csv replaces inherited
// radius/count, ...); the same layer giving both is an error. `name` is not inherited:
// a scene is named by its own file unless it says otherwise.
//
// Every message starts with "file:line" of the offending value (or the scene origin when
// the value is a default), then "key = value", then what is allowed.
#include "runtime/scene.hpp"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <new>
#include <numbers>
#include <optional>
#include <sstream>
#include <string_view>

#include <toml.hpp>

#include "runtime/units.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
namespace u = units;
using Value = toml::basic_value<toml::discard_comments, std::map, std::vector>;
using Table = Value::table_type;

constexpr double kPi = std::numbers::pi;
constexpr double kHexagonalLimit = 0.9069;  // pi / (2 sqrt 3): densest packing of equal disks
constexpr std::string_view kOverrideOrigin = "override ";

// ---------------------------------------------------------------- small helpers

std::string fmt(double x) {
  char buf[32];
  const auto r = std::to_chars(buf, buf + sizeof buf, x);
  return std::string(buf, r.ptr);
}

std::string fmt4(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.4g", x);
  return buf;
}

// Lengths and areas for people: "300 um", "1.257e+05 um^2".
std::string um(double x) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.6g um", x * 1e6);
  return buf;
}

std::string um2(double a) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.6g um^2", a * 1e12);
  return buf;
}

std::string_view trim(std::string_view s) {
  const auto space = [](char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n'; };
  while (!s.empty() && space(s.front())) s.remove_prefix(1);
  while (!s.empty() && space(s.back())) s.remove_suffix(1);
  return s;
}

std::string join(std::string_view prefix, std::string_view leaf) {
  return prefix.empty() ? std::string(leaf) : std::string(prefix) + "." + std::string(leaf);
}

std::string lower(std::string_view s) {
  std::string out(s);
  for (auto& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

// Optimal-string-alignment distance (Levenshtein plus adjacent transpositions).
std::size_t edit_distance(std::string_view a, std::string_view b) {
  const std::size_t n = a.size(), m = b.size();
  std::vector<std::vector<std::size_t>> d(n + 1, std::vector<std::size_t>(m + 1));
  for (std::size_t i = 0; i <= n; ++i) d[i][0] = i;
  for (std::size_t j = 0; j <= m; ++j) d[0][j] = j;
  for (std::size_t i = 1; i <= n; ++i)
    for (std::size_t j = 1; j <= m; ++j) {
      const std::size_t cost = a[i - 1] == b[j - 1] ? 0 : 1;
      d[i][j] = std::min({d[i - 1][j] + 1, d[i][j - 1] + 1, d[i - 1][j - 1] + cost});
      if (i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1])
        d[i][j] = std::min(d[i][j], d[i - 2][j - 2] + 1);
    }
  return d[n][m];
}

// True if `shorter` is an abbreviation of `longer`: same first letter, then a subsequence.
bool abbreviates(std::string_view shorter, std::string_view longer) {
  if (shorter.empty() || longer.empty() || shorter.size() > longer.size() || shorter[0] != longer[0])
    return false;
  std::size_t i = 0;
  for (const char c : longer)
    if (i < shorter.size() && c == shorter[i]) ++i;
  return i == shorter.size();
}

// The candidate closest to `word`: abbreviations either way ("kappa_n" ~ "kn",
// "cont" ~ "count") first, then by edit distance; ties go to the earlier candidate.
template <class Range>
std::string nearest(std::string_view word, const Range& candidates) {
  const std::string w = lower(word);
  std::string best;
  std::pair<bool, std::size_t> best_score{true, std::numeric_limits<std::size_t>::max()};
  for (std::string_view c : candidates) {
    const std::string lc = lower(c);
    const std::pair<bool, std::size_t> score{!(abbreviates(lc, w) || abbreviates(w, lc)),
                                             edit_distance(w, lc)};
    if (score < best_score) best_score = score, best = std::string(c);
  }
  return best;
}

bool parse_double(std::string_view s, double& out) {
  if (s.starts_with('+')) {
    s.remove_prefix(1);
    if (s.starts_with('+') || s.starts_with('-')) return false;
  }
  const auto r = std::from_chars(s.data(), s.data() + s.size(), out);
  return r.ec == std::errc() && r.ptr == s.data() + s.size();
}

// ---------------------------------------------------------------- locations

bool has_location(const Value& v) { return v.location().file_name() != "unknown file"; }

// "file:line" of a value; `origin` is the scene being loaded (named too when the value
// comes from a file it includes).
std::string where(const Value& v, const std::string& origin) {
  if (!has_location(v)) return origin;
  const auto loc = v.location();
  if (loc.file_name().starts_with(kOverrideOrigin)) return loc.file_name();
  std::string at = loc.file_name() + ":" + std::to_string(loc.line());
  if (loc.file_name() != origin) at += " (included by " + origin + ")";
  return at;
}

// The value as written in the file (for scalars), else a rendering of it.
std::string source_text(const Value& v) {
  if (has_location(v) && !v.is_table() && !v.is_array()) {
    const auto loc = v.location();
    const std::string& line = loc.line_str();
    const std::size_t col = loc.column() - 1, len = loc.region();
    if (loc.column() >= 1 && len > 0 && col + len <= line.size()) return line.substr(col, len);
  }
  switch (v.type()) {
    case toml::value_t::string: return "\"" + v.as_string().str + "\"";
    case toml::value_t::integer: return std::to_string(v.as_integer());
    case toml::value_t::floating: return fmt(v.as_floating());
    case toml::value_t::boolean: return v.as_boolean() ? "true" : "false";
    case toml::value_t::table: return "(a table)";
    case toml::value_t::array: return "(an array)";
    default: return "(a date/time)";
  }
}

[[noreturn]] void fail_node(const Value& v, const std::string& fallback, const std::string& msg) {
  throw SceneError(where(v, fallback) + ": " + msg);
}

[[noreturn]] void fail_value(const Value& v, const std::string& fallback, std::string_view key,
                             const std::string& problem) {
  fail_node(v, fallback, std::string(key) + " = " + source_text(v) + ": " + problem);
}

// ---------------------------------------------------------------- schema

enum class Kind { Table, List, Quantity, Number, Integer, Bool, String };

struct Spec {
  std::string_view key;
  Kind kind;
  u::Dim dim = u::Dimensionless;
};

constexpr Spec kSchema[] = {
    {"name", Kind::String},
    {"include", Kind::String},
    {"box", Kind::Table},
    {"box.width", Kind::Quantity, u::Length},
    {"box.height", Kind::Quantity, u::Length},
    {"box.walls", Kind::Table},
    {"box.walls.left", Kind::Bool},
    {"box.walls.right", Kind::Bool},
    {"box.walls.bottom", Kind::Bool},
    {"box.walls.top", Kind::Bool},
    {"particles", Kind::Table},
    {"particles.count", Kind::Integer},
    {"particles.radius", Kind::Quantity, u::Length},
    {"particles.radius_min", Kind::Quantity, u::Length},
    {"particles.radius_max", Kind::Quantity, u::Length},
    {"particles.mass_scale", Kind::Quantity, u::Mass},
    {"particles.areal_density", Kind::Quantity, u::ArealDensity},
    {"particles.seed", Kind::Integer},
    {"particles.max_attempts", Kind::Integer},
    {"particles.csv", Kind::String},
    {"particles.list", Kind::List},
    {"particles.list.x", Kind::Quantity, u::Length},
    {"particles.list.y", Kind::Quantity, u::Length},
    {"particles.list.r", Kind::Quantity, u::Length},
    {"particles.list.vx", Kind::Quantity, u::Velocity},
    {"particles.list.vy", Kind::Quantity, u::Velocity},
    {"particles.list.theta", Kind::Quantity, u::Angle},
    {"particles.list.omega", Kind::Quantity, u::AngularVelocity},
    {"contact", Kind::Table},
    {"contact.kn", Kind::Quantity, u::Stiffness},
    {"contact.kt", Kind::Quantity, u::Stiffness},
    {"contact.gamma_n", Kind::Quantity, u::Damping},
    {"contact.restitution", Kind::Number},
    {"contact.gamma_t", Kind::Quantity, u::Damping},
    {"contact.mu_s", Kind::Number},
    {"contact.mu_d", Kind::Number},
    {"attraction", Kind::Table},
    {"attraction.epsilon_min", Kind::Quantity, u::Energy},
    {"attraction.cutoff_factor", Kind::Number},
    {"attraction.shifted_force", Kind::Bool},
    {"field", Kind::Table},
    {"field.gravity", Kind::Quantity, u::Acceleration},
    {"field.gamma_b", Kind::Quantity, u::Damping},
    {"effects", Kind::Table},
    {"effects.gravity", Kind::Bool},
    {"effects.normal_damping", Kind::Bool},
    {"effects.friction", Kind::Bool},
    {"effects.rotation", Kind::Bool},
    {"effects.attraction", Kind::Bool},
    {"effects.background_friction", Kind::Bool},
    {"run", Kind::Table},
    {"run.dt", Kind::Quantity, u::Time},
    {"run.duration", Kind::Quantity, u::Time},
    {"run.stop", Kind::String},
    {"run.settle_fraction", Kind::Number},
    {"run.settle_max_time", Kind::Quantity, u::Time},
    {"run.settle_check_interval", Kind::Quantity, u::Time},
    {"run.max_overlap_fraction", Kind::Number},
    {"output", Kind::Table},
    {"output.trajectory_interval", Kind::Quantity, u::Time},
    {"output.observables_interval", Kind::Quantity, u::Time},
    {"neighbor", Kind::Table},
    {"neighbor.skin", Kind::Quantity, u::Length},
    {"neighbor.sort_every", Kind::Integer},
    {"analysis", Kind::Table},
    {"analysis.inner_margin", Kind::Quantity, u::Length},
};

const Spec* find_spec(std::string_view key) {
  for (const auto& s : kSchema)
    if (s.key == key) return &s;
  return nullptr;
}

const Spec& spec(std::string_view key) {
  const Spec* s = find_spec(key);
  if (!s) throw std::logic_error("scene schema has no key " + std::string(key));
  return *s;
}

std::string_view parent_of(std::string_view key) {
  const auto dot = key.rfind('.');
  return dot == std::string_view::npos ? std::string_view() : key.substr(0, dot);
}

std::string_view leaf_of(std::string_view key) {
  const auto dot = key.rfind('.');
  return dot == std::string_view::npos ? key : key.substr(dot + 1);
}

bool kind_fits(Kind k, const Value& v) {
  switch (k) {
    case Kind::Table: return v.is_table();
    case Kind::List: return v.is_array();
    case Kind::Quantity:
    case Kind::String: return v.is_string();
    case Kind::Number: return v.is_floating() || v.is_integer();
    case Kind::Integer: return v.is_integer();
    case Kind::Bool: return v.is_boolean();
  }
  return false;
}

// " (did you mean 'contact.kn'?)" for an unknown key `leaf` in table `schema_prefix`.
std::string suggestion(std::string_view schema_prefix, const std::string& shown_prefix,
                       std::string_view leaf, const Value& v) {
  const Spec* elsewhere = nullptr;
  const Spec* container = find_spec(schema_prefix);
  const bool in_list = container && container->kind == Kind::List;
  for (const auto& s : kSchema) {
    if (in_list) break;
    if (lower(leaf_of(s.key)) != lower(leaf) || parent_of(s.key) == schema_prefix) continue;
    if (!elsewhere || (kind_fits(s.kind, v) && !kind_fits(elsewhere->kind, v))) elsewhere = &s;
  }
  if (elsewhere) return " (did you mean '" + std::string(elsewhere->key) + "'?)";
  std::vector<std::string_view> siblings;
  for (const auto& s : kSchema)
    if (parent_of(s.key) == schema_prefix) siblings.push_back(leaf_of(s.key));
  if (siblings.empty()) return "";
  return " (did you mean '" + join(shown_prefix, nearest(leaf, siblings)) + "'?)";
}

void check_keys(const Value& table, std::string_view schema_prefix, const std::string& shown_prefix,
                const std::string& origin) {
  for (const auto& [k, v] : table.as_table()) {
    const std::string skey = join(schema_prefix, k), shown = join(shown_prefix, k);
    const Spec* s = find_spec(skey);
    if (!s) {
      const char* what = v.is_table() ? "unknown table '" : "unknown key '";
      fail_node(v, origin, what + shown + "'" + suggestion(schema_prefix, shown_prefix, k, v));
    }
    if (s->kind == Kind::Table) {
      if (!v.is_table()) fail_value(v, origin, shown, "expected a table ([" + shown + "])");
      check_keys(v, skey, shown, origin);
    } else if (s->kind == Kind::List) {
      if (!v.is_array())
        fail_value(v, origin, shown, "expected an array of tables ([[" + shown + "]])");
      const auto& items = v.as_array();
      for (std::size_t i = 0; i < items.size(); ++i) {
        const std::string item = shown + "[" + std::to_string(i) + "]";
        if (!items[i].is_table()) fail_value(items[i], origin, item, "expected a table");
        check_keys(items[i], skey, item, origin);
      }
    }
  }
}

// ---------------------------------------------------------------- merging

// Keys of `table` that a layer setting `key` removes from the layers below it.
std::vector<std::string> displaced_by(std::string_view table, std::string_view key) {
  if (table == "contact") {
    if (key == "gamma_n") return {"restitution"};
    if (key == "restitution") return {"gamma_n"};
  } else if (table == "particles") {
    if (key == "mass_scale") return {"areal_density"};
    if (key == "areal_density") return {"mass_scale"};
    if (key == "radius") return {"radius_min", "radius_max", "csv", "list"};
    if (key == "radius_min" || key == "radius_max") return {"radius", "csv", "list"};
    if (key == "csv") return {"list", "count", "radius", "radius_min", "radius_max"};
    if (key == "list") return {"csv", "count", "radius", "radius_min", "radius_max"};
  }
  return {};
}

void merge(Value& lower_layer, const Value& upper, const std::string& path) {
  auto& low = lower_layer.as_table();
  const auto& up = upper.as_table();
  for (const auto& [k, v] : up)
    for (const auto& gone : displaced_by(path, k))
      if (!up.contains(gone)) low.erase(gone);
  for (const auto& [k, v] : up) {
    auto it = low.find(k);
    if (it != low.end() && it->second.is_table() && v.is_table())
      merge(it->second, v, join(path, k));
    else
      low.insert_or_assign(k, v);
  }
}

// ---------------------------------------------------------------- files and includes

std::string read_text(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw SceneError("cannot open scene file '" + path.string() + "'");
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// TOML text must be UTF-8, and toml11 3.7 reads past the end of its buffer on some
// invalid sequences (found by fuzzing: a literal string holding a lone lead byte, '\xd2',
// then failed with std::length_error instead of a syntax error). Invalid UTF-8 is refused
// before parsing.
void check_utf8(std::string_view t, const std::string& name) {
  int line = 1;
  for (std::size_t i = 0; i < t.size();) {
    const auto c = static_cast<unsigned char>(t[i]);
    if (c < 0x80) {
      line += c == '\n';
      ++i;
      continue;
    }
    const std::size_t len = c >= 0xC2 && c <= 0xDF ? 2 : c >= 0xE0 && c <= 0xEF ? 3 : c >= 0xF0 && c <= 0xF4 ? 4 : 0;
    bool ok = len > 0 && i + len <= t.size();
    for (std::size_t k = 1; ok && k < len; ++k) ok = (static_cast<unsigned char>(t[i + k]) & 0xC0) == 0x80;
    if (ok) {
      const auto c1 = static_cast<unsigned char>(t[i + 1]);
      ok = !(c == 0xE0 && c1 < 0xA0) && !(c == 0xED && c1 > 0x9F) &&  // overlong, surrogates
           !(c == 0xF0 && c1 < 0x90) && !(c == 0xF4 && c1 > 0x8F);    // overlong, > U+10FFFF
    }
    if (!ok) {
      char hex[8];
      std::snprintf(hex, sizeof hex, "0x%02x", c);
      throw SceneError(name + ":" + std::to_string(line) + ": not valid UTF-8 (byte " + hex +
                       "); scene files must be UTF-8 text");
    }
    i += len;
  }
}

// toml11 parses nested arrays and inline tables recursively, and every table level is a
// level of recursion again when the tree is merged or destroyed: a file nested a few
// thousand levels deep (a = [[[[...]]]], or a key a.a.a... with that many parts) would
// overflow the stack. A scene needs at most 4 levels, so deeper input is refused before
// it is parsed. The scan skips strings and comments, counts open [ and { and the dots of
// each chain of key parts (a float has at most one dot, so it never comes near the limit).
constexpr int kMaxNesting = 64;

void check_nesting(std::string_view t, const std::string& name) {
  const auto is_bare = [](char c) { return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-'; };
  int depth = 0, dots = 0, line = 1;
  enum { None, Part, Dot } chain = None;  // within a chain of key parts a.b."c"
  const auto too_deep = [&](const char* what) {
    throw SceneError(name + ":" + std::to_string(line) + ": " + what + " nested deeper than " +
                     std::to_string(kMaxNesting) + " levels (a scene needs at most 4)");
  };
  const auto part = [&] {
    if (chain != Part && chain != Dot) dots = 0;
    chain = Part;
  };
  for (std::size_t i = 0; i < t.size(); ++i) {
    const char c = t[i];
    if (c == '#') {
      while (i + 1 < t.size() && t[i + 1] != '\n') ++i;
      chain = None;
    } else if (c == '"' || c == '\'') {  // a string: skip it (escapes only in "..." strings)
      const bool multi = t.substr(i, 3) == std::string(3, c);
      std::size_t j = i + (multi ? 3 : 1);
      for (; j < t.size(); ++j) {
        if (t[j] == '\n') {
          ++line;
          if (!multi) break;  // unterminated: toml11 reports it
        } else if (c == '"' && t[j] == '\\') {
          if (j + 1 < t.size() && t[j + 1] == '\n') ++line;
          ++j;
        } else if (t[j] == c && !multi) {
          break;
        } else if (multi && t.substr(j, 3) == std::string(3, c)) {
          // Up to two more quotes before the closing three belong to the string.
          for (int extra = 0; extra < 2 && j + 3 < t.size() && t[j + 3] == c; ++extra) ++j;
          j += 2;
          break;
        }
      }
      i = std::min(j, t.size());
      part();
    } else if (is_bare(c)) {
      part();
    } else if (c == '.') {
      if (chain == Part) {
        chain = Dot;
        if (++dots > kMaxNesting) too_deep("keys");
      } else {
        chain = None;
      }
    } else if (c == ' ' || c == '\t') {
      // whitespace may separate key parts and dots: a . b
    } else {
      chain = None;
      if (c == '\n') ++line;
      if (c == '[' || c == '{') {
        if (++depth > kMaxNesting) too_deep("arrays or inline tables");
      } else if ((c == ']' || c == '}') && depth > 0) {
        --depth;
      }
    }
  }
}

Value parse_toml(const std::string& text, const std::string& name) {
  check_utf8(text, name);
  check_nesting(text, name);
  std::istringstream in(text);
  try {
    return toml::parse<toml::discard_comments, std::map, std::vector>(in, name);
  } catch (const toml::syntax_error& e) {
    throw SceneError(name + ": TOML syntax error:\n" + e.what());
  } catch (const std::bad_alloc&) {
    throw;
  } catch (const std::exception& e) {  // anything else toml11 throws on bad text is bad input too
    throw SceneError(name + ": TOML parser error: " + e.what());
  }
}

Value load_layers(const fs::path& path, std::vector<fs::path>& stack);

// Applies `doc`'s include (relative to `dir`), returning the merged tree.
Value resolve_includes(Value doc, const fs::path& dir, std::vector<fs::path>& stack,
                       const std::string& origin) {
  if (!doc.is_table()) return doc;
  auto& table = doc.as_table();
  const auto it = table.find("include");
  if (it == table.end()) return doc;
  const Value inc = it->second;
  table.erase(it);
  if (!inc.is_string()) fail_value(inc, origin, "include", "expected a file name (string)");
  const fs::path target = (dir / inc.as_string().str).lexically_normal();
  if (!fs::is_regular_file(target))
    fail_value(inc, origin, "include", "file '" + target.string() + "' not found");
  const fs::path canon = fs::weakly_canonical(target);
  if (std::find(stack.begin(), stack.end(), canon) != stack.end()) {
    std::string chain;
    for (const auto& p : stack) chain += p.filename().string() + " -> ";
    fail_value(inc, origin, "include", "include cycle: " + chain + canon.filename().string());
  }
  Value base = load_layers(target, stack);
  base.as_table().erase("name");
  merge(base, doc, "");
  return base;
}

Value load_layers(const fs::path& path, std::vector<fs::path>& stack) {
  stack.push_back(fs::weakly_canonical(path));
  Value doc = parse_toml(read_text(path), path.string());
  Value merged = resolve_includes(std::move(doc), path.parent_path(), stack, path.string());
  stack.pop_back();
  return merged;
}

// ---------------------------------------------------------------- overrides

std::string toml_quoted(std::string_view s) {
  std::string out = "\"";
  for (const char c : s) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\u%04x", static_cast<unsigned>(c));
      out += buf;
    } else {
      out += c;
    }
  }
  return out + "\"";
}

void apply_override(Value& root, const std::string& text) {
  const std::string origin = std::string(kOverrideOrigin) + "'" + text + "'";
  const auto eq = text.find('=');
  if (eq == std::string::npos)
    throw SceneError(origin + ": expected key=value with a dotted key, e.g. contact.kn=1e12 N/m");
  const std::string key(trim(std::string_view(text).substr(0, eq)));
  const std::string raw(trim(std::string_view(text).substr(eq + 1)));

  std::vector<std::string> parts;
  for (std::size_t start = 0;;) {
    const auto dot = key.find('.', start);
    parts.emplace_back(trim(std::string_view(key).substr(start, dot - start)));
    if (dot == std::string::npos) break;
    start = dot + 1;
  }
  if (parts.size() > static_cast<std::size_t>(kMaxNesting))
    throw SceneError(std::string(kOverrideOrigin) + "'" + text.substr(0, 40) + "...': the key has more than " +
                     std::to_string(kMaxNesting) + " parts; scene keys have at most 3 dots (e.g. box.walls.left)");
  for (const auto& p : parts) {
    const bool ok = !p.empty() && std::all_of(p.begin(), p.end(), [](char c) {
      return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-';
    });
    if (!ok) throw SceneError(origin + ": '" + key + "' is not a dotted key such as contact.kn");
  }
  if (key == "include") throw SceneError(origin + ": include cannot be set by an override");

  // A value that is valid TOML (number, bool, quoted string, inline table) is taken as
  // such; anything else ("1e12 N/m", settled) as a bare string.
  std::optional<Value> parsed;
  if (!raw.empty()) {
    try {
      parsed = parse_toml("v = " + raw + "\n", origin);
    } catch (const SceneError&) {
    }
  }
  if (!parsed) parsed = parse_toml("v = " + toml_quoted(raw) + "\n", origin);

  const Value* cur = &root;
  std::string path;
  for (std::size_t i = 0; i + 1 < parts.size() && cur; ++i) {
    path = join(path, parts[i]);
    const auto& t = cur->as_table();
    const auto it = t.find(parts[i]);
    if (it == t.end()) break;
    if (!it->second.is_table()) throw SceneError(origin + ": '" + path + "' is not a table");
    cur = &it->second;
  }

  Value layer = parsed->as_table().at("v");
  for (auto p = parts.rbegin(); p != parts.rend(); ++p) layer = Value(Table{{*p, layer}});
  merge(root, layer, "");
}

// ---------------------------------------------------------------- particle CSV

struct CsvRow {
  ParticleInit p;
  int line;
};

// Parses CSV text; `path` names it in messages ("path:line: ...").
std::vector<CsvRow> parse_csv_rows(const std::string& text, const std::string& path) {
  std::istringstream in(text);

  static constexpr std::pair<std::string_view, double ParticleInit::*> kColumns[] = {
      {"x", &ParticleInit::x},         {"y", &ParticleInit::y},   {"r", &ParticleInit::r},
      {"vx", &ParticleInit::vx},       {"vy", &ParticleInit::vy}, {"theta", &ParticleInit::theta},
      {"omega", &ParticleInit::omega},
  };
  const auto split = [](std::string_view line) {
    std::vector<std::string_view> fields;
    for (std::size_t start = 0;;) {
      const auto comma = line.find(',', start);
      fields.push_back(trim(line.substr(start, comma - start)));
      if (comma == std::string_view::npos) return fields;
      start = comma + 1;
    }
  };

  std::vector<double ParticleInit::*> columns;
  std::vector<std::string_view> names;
  std::vector<CsvRow> rows;
  std::string line;
  for (int lineno = 1; std::getline(in, line); ++lineno) {
    const auto content = trim(line);
    if (content.empty() || content.front() == '#') continue;
    const std::string at = path + ":" + std::to_string(lineno) + ": ";
    const auto fields = split(content);
    if (columns.empty()) {
      std::vector<std::string_view> known;
      for (const auto& c : kColumns) known.push_back(c.first);
      for (const auto f : fields) {
        const auto it = std::find_if(std::begin(kColumns), std::end(kColumns),
                                     [&](const auto& c) { return c.first == f; });
        if (it == std::end(kColumns))
          throw SceneError(at + "unknown column '" + std::string(f) + "' (did you mean '" +
                           nearest(f, known) + "'? columns are x, y, r, vx, vy, theta, omega)");
        if (std::find(names.begin(), names.end(), f) != names.end())
          throw SceneError(at + "column '" + std::string(f) + "' appears twice");
        columns.push_back(it->second);
        names.push_back(it->first);
      }
      for (const std::string_view required : {"x", "y", "r"})
        if (std::find(names.begin(), names.end(), required) == names.end())
          throw SceneError(at + "header lacks the required column '" + std::string(required) +
                           "' (needs x, y, r)");
      continue;
    }
    if (fields.size() != columns.size())
      throw SceneError(at + "expected " + std::to_string(columns.size()) + " fields, found " +
                       std::to_string(fields.size()));
    CsvRow row{{}, lineno};
    for (std::size_t i = 0; i < fields.size(); ++i) {
      double v = 0;
      if (!parse_double(fields[i], v))
        throw SceneError(at + "column '" + std::string(names[i]) + "': '" + std::string(fields[i]) +
                         "' is not a number (SI units, no suffix)");
      if (!std::isfinite(v))
        throw SceneError(at + "column '" + std::string(names[i]) + "': value is not finite");
      row.p.*columns[i] = v;
    }
    if (!(row.p.r > 0)) throw SceneError(at + "r = " + fmt(row.p.r) + ": must be > 0");
    rows.push_back(row);
  }
  if (columns.empty()) throw SceneError("particle CSV '" + path + "': no header line (x,y,r,...)");
  return rows;
}

std::vector<CsvRow> read_csv_rows(const std::string& path) {
  if (!fs::is_regular_file(path)) throw SceneError("particle CSV '" + path + "' not found");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw SceneError("particle CSV '" + path + "': cannot open");
  std::ostringstream ss;
  ss << in.rdbuf();
  if (in.bad()) throw SceneError("particle CSV '" + path + "': read error");
  return parse_csv_rows(ss.str(), path);
}

// ---------------------------------------------------------------- conversion

class SceneReader {
 public:
  SceneReader(const Value& root, std::string origin) : root_(root), origin_(std::move(origin)) {}

  SceneConfig read(const std::string& default_name, const std::string& source_path);

 private:
  const Value& root_;
  std::string origin_;

  const Value* find(std::string_view key) const {
    const Value* cur = &root_;
    std::size_t start = 0;
    while (cur) {
      const auto dot = key.find('.', start);
      if (!cur->is_table()) return nullptr;
      const auto& t = cur->as_table();
      const auto it = t.find(std::string(key.substr(start, dot - start)));
      cur = it == t.end() ? nullptr : &it->second;
      if (dot == std::string_view::npos) break;
      start = dot + 1;
    }
    return cur;
  }

  [[noreturn]] void fail(const Value& v, std::string_view key, const std::string& problem) const {
    fail_value(v, origin_, key, problem);
  }

  // Fails on `key`: at its value if given, else at the origin with the default shown.
  [[noreturn]] void fail_key(std::string_view key, const std::string& shown,
                             const std::string& problem) const {
    if (const Value* v = find(key)) fail(*v, key, problem);
    throw SceneError(origin_ + ": " + std::string(key) + " = " + shown + " (default): " + problem);
  }

  void require(bool ok, std::string_view key, double value, const std::string& rule) const {
    if (ok) return;
    const Spec& s = spec(key);
    fail_key(key, fmt(value) + (s.kind == Kind::Quantity ? " " + u::si_unit(s.dim) : ""), rule);
  }

  double to_quantity(const Value& v, const std::string& key, u::Dim dim) const {
    if (v.is_string()) {
      try {
        return u::parse_quantity(v.as_string().str, dim, key);
      } catch (const SceneError& e) {
        throw SceneError(where(v, origin_) + ": " + e.what());
      }
    }
    if (v.is_integer() || v.is_floating()) {
      if (dim == u::Dimensionless) return v.is_integer() ? double(v.as_integer()) : v.as_floating();
      fail(v, key, "missing unit, expected " + u::describe(dim) + " (write it as a string, e.g. \"" +
                       source_text(v) + " <unit>\")");
    }
    fail(v, key, "expected " + u::describe(dim) + ", written as a string with a unit");
  }

  double to_number(const Value& v, const std::string& key) const {
    if (!v.is_integer() && !v.is_floating())
      fail(v, key, v.is_string() ? "expected a plain number, not a string" : "expected a number");
    const double x = v.is_integer() ? double(v.as_integer()) : v.as_floating();
    if (!std::isfinite(x)) fail(v, key, "must be finite");
    return x;
  }

  std::optional<double> quantity(std::string_view key) const {
    const Value* v = find(key);
    if (!v) return std::nullopt;
    return to_quantity(*v, std::string(key), spec(key).dim);
  }

  std::optional<double> number(std::string_view key) const {
    const Value* v = find(key);
    if (!v) return std::nullopt;
    return to_number(*v, std::string(key));
  }

  std::optional<long long> integer(std::string_view key) const {
    const Value* v = find(key);
    if (!v) return std::nullopt;
    if (!v->is_integer()) fail(*v, key, "expected an integer");
    return v->as_integer();
  }

  std::optional<bool> boolean(std::string_view key) const {
    const Value* v = find(key);
    if (!v) return std::nullopt;
    if (!v->is_boolean()) fail(*v, key, "expected true or false");
    return v->as_boolean();
  }

  std::optional<std::string> string(std::string_view key) const {
    const Value* v = find(key);
    if (!v) return std::nullopt;
    if (!v->is_string()) fail(*v, key, "expected a string");
    return v->as_string().str;
  }

  template <class T>
  void set(T& field, const std::optional<T>& v) const {
    if (v) field = *v;
  }

  void read_particles(SceneConfig& cfg) const;
  std::vector<std::pair<ParticleInit, std::string>> explicit_particles(const Value*& node,
                                                                      std::string& key) const;
  void check_capacity(const SceneConfig& cfg) const;
};

// Explicit particles with a label ("file:line: " prefix) each; sets node/key to the source.
std::vector<std::pair<ParticleInit, std::string>> SceneReader::explicit_particles(
    const Value*& node, std::string& key) const {
  std::vector<std::pair<ParticleInit, std::string>> out;
  if (const Value* csv = find("particles.csv")) {
    node = csv;
    key = "particles.csv";
    const auto name = string(key).value();
    const std::string file = csv->location().file_name();
    const fs::path dir = has_location(*csv) && !file.starts_with(kOverrideOrigin)
                             ? fs::path(file).parent_path()
                             : fs::path();
    const std::string path = (dir / name).lexically_normal().string();
    std::vector<CsvRow> rows;
    try {
      rows = read_csv_rows(path);
    } catch (const SceneError& e) {
      fail(*csv, key, e.what());
    }
    // Row labels name the scene key too, like the CSV reader's own messages above.
    const std::string prefix = where(*csv, origin_) + ": " + key + " = " + source_text(*csv) + ": ";
    for (const auto& r : rows) out.emplace_back(r.p, prefix + path + ":" + std::to_string(r.line));
  } else if (const Value* list = find("particles.list")) {
    node = list;
    key = "particles.list";
    const auto& items = list->as_array();
    for (std::size_t i = 0; i < items.size(); ++i) {
      const auto& item = items[i];
      const std::string label = "particles.list[" + std::to_string(i) + "]";
      const auto get = [&](std::string_view leaf, bool required, double fallback) {
        const auto& t = item.as_table();
        const auto it = t.find(std::string(leaf));
        if (it == t.end()) {
          if (required)
            fail_node(item, origin_, label + ": missing required key '" + std::string(leaf) + "'");
          return fallback;
        }
        return to_quantity(it->second, label + "." + std::string(leaf),
                           spec(join("particles.list", leaf)).dim);
      };
      ParticleInit p;
      p.x = get("x", true, 0);
      p.y = get("y", true, 0);
      p.r = get("r", true, 0);
      p.vx = get("vx", false, 0);
      p.vy = get("vy", false, 0);
      p.theta = get("theta", false, 0);
      p.omega = get("omega", false, 0);
      out.emplace_back(p, where(item, origin_) + ": " + label);
    }
  }
  return out;
}

void SceneReader::read_particles(SceneConfig& cfg) const {
  const auto count = integer("particles.count");
  if (count) require(*count >= 1 && *count <= std::numeric_limits<int>::max(), "particles.count",
                     double(*count), "must be an integer >= 1");

  const auto mass_scale = quantity("particles.mass_scale");
  const auto density = quantity("particles.areal_density");
  if (mass_scale && density)
    fail(*find("particles.areal_density"), "particles.areal_density",
         "give either particles.mass_scale or particles.areal_density, not both");
  if (mass_scale) {
    require(*mass_scale > 0, "particles.mass_scale", *mass_scale, "must be > 0");
    cfg.areal_density = *mass_scale / (kPi * 1e-12);
  }
  if (density) {
    require(*density > 0, "particles.areal_density", *density, "must be > 0");
    cfg.areal_density = *density;
  }

  if (const auto seed = integer("particles.seed")) {
    require(*seed >= 0, "particles.seed", double(*seed), "must be an integer >= 0");
    cfg.seed = static_cast<std::uint64_t>(*seed);
  }
  if (const auto attempts = integer("particles.max_attempts")) {
    require(*attempts >= 1, "particles.max_attempts", double(*attempts), "must be an integer >= 1");
    cfg.max_attempts = *attempts;
  }

  const auto radius = quantity("particles.radius");
  const auto rmin = quantity("particles.radius_min");
  const auto rmax = quantity("particles.radius_max");
  if (find("particles.csv") && find("particles.list"))
    fail(*find("particles.list"), "particles.list",
         "give explicit particles either as particles.csv or as [[particles.list]], not both");

  const Value* node = nullptr;
  std::string key;
  const auto listed = explicit_particles(node, key);
  if (node) {
    for (const std::string_view k : {"particles.radius", "particles.radius_min", "particles.radius_max"})
      if (const Value* v = find(k))
        fail(*v, k, "cannot be combined with explicit particles (" + key + "); the radii come from the list");
    if (listed.empty()) fail(*node, key, "lists no particles");
    if (count && *count != static_cast<long long>(listed.size()))
      fail(*find("particles.count"), "particles.count",
           "differs from the " + std::to_string(listed.size()) + " particles in " + key +
               " (leave count out, it is set from the list)");
    cfg.count = static_cast<int>(listed.size());
    cfg.radius_min = std::numeric_limits<double>::infinity();
    cfg.radius_max = 0;
    for (const auto& [p, label] : listed) {
      if (!(p.r > 0)) throw SceneError(label + ": r = " + fmt(p.r) + ": must be > 0");
      const bool inside = p.x - p.r >= 0 && p.x + p.r <= cfg.width && p.y - p.r >= 0 &&
                          p.y + p.r <= cfg.height;
      if (!inside)
        throw SceneError(label + ": disk at (x, y) = (" + um(p.x) + ", " + um(p.y) + ") with r = " +
                         um(p.r) + " is not fully inside the " + um(cfg.width) + " x " +
                         um(cfg.height) + " box (needs r <= x <= W - r and r <= y <= H - r)");
      cfg.radius_min = std::min(cfg.radius_min, p.r);
      cfg.radius_max = std::max(cfg.radius_max, p.r);
      cfg.explicit_particles.push_back(p);
    }
    return;
  }

  if (!count)
    throw SceneError(origin_ + ": particles.count is missing: give the number of disks, or explicit "
                                "particles with particles.csv or [[particles.list]]");
  cfg.count = static_cast<int>(*count);
  if (radius && (rmin || rmax))
    fail(*find(rmin ? "particles.radius_min" : "particles.radius_max"),
         rmin ? "particles.radius_min" : "particles.radius_max",
         "give either particles.radius (monosized) or radius_min and radius_max, not both");
  if (rmin.has_value() != rmax.has_value()) {
    const std::string_view given = rmin ? "particles.radius_min" : "particles.radius_max";
    fail(*find(given), given, "particles.radius_min and particles.radius_max must be given together");
  }
  if (radius) {
    require(*radius > 0, "particles.radius", *radius, "must be > 0");
    cfg.radius_min = cfg.radius_max = *radius;
  }
  if (rmin) {
    require(*rmin > 0, "particles.radius_min", *rmin, "must be > 0");
    require(*rmax > 0, "particles.radius_max", *rmax, "must be > 0");
    require(*rmin <= *rmax, "particles.radius_min", *rmin,
            "must be <= particles.radius_max = " + um(*rmax));
    cfg.radius_min = *rmin;
    cfg.radius_max = *rmax;
  }
  check_capacity(cfg);
}

void SceneReader::check_capacity(const SceneConfig& cfg) const {
  const std::string_view rkey = find("particles.radius") ? "particles.radius" : "particles.radius_max";
  const double diameter = 2 * cfg.radius_max;
  if (diameter > cfg.width || diameter > cfg.height)
    fail_key(rkey, fmt(cfg.radius_max) + " m",
             "a disk of diameter " + um(diameter) + " does not fit in the " + um(cfg.width) + " x " +
                 um(cfg.height) + " box");
  const double disks = cfg.count * kPi * cfg.radius_min * cfg.radius_min;
  const double room = kHexagonalLimit * cfg.width * cfg.height;
  if (disks > room)
    fail_key("particles.count", std::to_string(cfg.count),
             "the box is too small: " + std::to_string(cfg.count) + " disks of radius >= " +
                 um(cfg.radius_min) + " cover at least " + um2(disks) +
                 ", more than the hexagonal packing limit 0.9069 x W x H = " + um2(room) +
                 " of the " + um(cfg.width) + " x " + um(cfg.height) + " box");
}

// When contacts are overdamped because the particles are absurdly light, the deeper
// problem is the mass scale: say so (this is how the paper's literal density fails).
std::string light_particles_note(const SceneConfig& cfg, double m_eff) {
  const double omega_dt = std::sqrt(cfg.kn / m_eff) * cfg.dt;
  if (!(omega_dt > 1)) return "";
  return ". The particles are also far too light for run.dt: sqrt(k_n/m_eff) dt = " + fmt4(omega_dt) +
         " where SPEC 6 requires <= 1 (dt would have to be <= " + fmt4(cfg.dt / omega_dt) +
         " s). This is the literal SI reading of the paper's density (rho = 100/pi kg/m^2 gives m(2 um) = " +
         fmt4(cfg.mass_of(2e-6)) + " kg); SPEC 7 reads the mass scale as m = 4 (R/1 um)^2 kg instead";
}

SceneConfig SceneReader::read(const std::string& default_name, const std::string& source_path) {
  check_keys(root_, "", "", origin_);

  SceneConfig cfg;
  cfg.name = string("name").value_or(default_name);
  if (cfg.name.empty()) fail_key("name", "\"\"", "must not be empty");
  cfg.source_path = source_path;

  set(cfg.width, quantity("box.width"));
  set(cfg.height, quantity("box.height"));
  require(cfg.width > 0, "box.width", cfg.width, "must be > 0");
  require(cfg.height > 0, "box.height", cfg.height, "must be > 0");
  set(cfg.walls.left, boolean("box.walls.left"));
  set(cfg.walls.right, boolean("box.walls.right"));
  set(cfg.walls.bottom, boolean("box.walls.bottom"));
  set(cfg.walls.top, boolean("box.walls.top"));

  set(cfg.kn, quantity("contact.kn"));
  set(cfg.kt, quantity("contact.kt"));
  set(cfg.gamma_t, quantity("contact.gamma_t"));
  set(cfg.mu_s, number("contact.mu_s"));
  set(cfg.mu_d, number("contact.mu_d"));
  require(cfg.kn > 0, "contact.kn", cfg.kn, "must be > 0");
  require(cfg.kt >= 0, "contact.kt", cfg.kt, "must be >= 0");
  require(cfg.gamma_t >= 0, "contact.gamma_t", cfg.gamma_t, "must be >= 0");
  require(cfg.mu_s >= 0, "contact.mu_s", cfg.mu_s, "must be >= 0");
  require(cfg.mu_d >= 0 && cfg.mu_d <= cfg.mu_s, "contact.mu_d", cfg.mu_d,
          "must satisfy 0 <= mu_d <= mu_s (contact.mu_s = " + fmt(cfg.mu_s) + ")");
  const auto gamma_n = quantity("contact.gamma_n");
  const auto restitution = number("contact.restitution");
  if (gamma_n && restitution)
    fail(*find("contact.restitution"), "contact.restitution",
         "give either contact.gamma_n or contact.restitution, not both");
  if (restitution) {
    require(*restitution > 0 && *restitution <= 1, "contact.restitution", *restitution,
            "must be in (0, 1]");
    cfg.damping_input = DampingInput::Restitution;
    cfg.restitution = *restitution;
  }
  set(cfg.gamma_n, gamma_n);
  require(cfg.gamma_n >= 0, "contact.gamma_n", cfg.gamma_n, "must be >= 0");

  set(cfg.epsilon_min, quantity("attraction.epsilon_min"));
  set(cfg.cutoff_factor, number("attraction.cutoff_factor"));
  set(cfg.shifted_force, boolean("attraction.shifted_force"));
  require(cfg.epsilon_min <= 0, "attraction.epsilon_min", cfg.epsilon_min,
          "must be <= 0 (the paper's sign: the depth of the well is -epsilon_min)");
  require(cfg.cutoff_factor > 1, "attraction.cutoff_factor", cfg.cutoff_factor, "must be > 1");

  set(cfg.gravity, quantity("field.gravity"));
  set(cfg.gamma_b, quantity("field.gamma_b"));
  require(cfg.gamma_b >= 0, "field.gamma_b", cfg.gamma_b, "must be >= 0");

  set(cfg.effects.gravity, boolean("effects.gravity"));
  set(cfg.effects.normal_damping, boolean("effects.normal_damping"));
  set(cfg.effects.friction, boolean("effects.friction"));
  set(cfg.effects.rotation, boolean("effects.rotation"));
  set(cfg.effects.attraction, boolean("effects.attraction"));
  set(cfg.effects.background_friction, boolean("effects.background_friction"));

  set(cfg.dt, quantity("run.dt"));
  set(cfg.duration, quantity("run.duration"));
  set(cfg.settle_fraction, number("run.settle_fraction"));
  set(cfg.settle_max_time, quantity("run.settle_max_time"));
  set(cfg.settle_check_interval, quantity("run.settle_check_interval"));
  set(cfg.max_overlap_fraction, number("run.max_overlap_fraction"));
  require(cfg.max_overlap_fraction >= 1 && cfg.max_overlap_fraction < 2, "run.max_overlap_fraction",
          cfg.max_overlap_fraction, "must be in [1, 2) (overlap relative to the smaller radius)");
  require(cfg.dt > 0, "run.dt", cfg.dt, "must be > 0");
  require(cfg.duration > 0, "run.duration", cfg.duration, "must be > 0");
  require(cfg.settle_fraction > 0 && cfg.settle_fraction < 1, "run.settle_fraction",
          cfg.settle_fraction, "must be in (0, 1)");
  require(cfg.settle_max_time > 0, "run.settle_max_time", cfg.settle_max_time, "must be > 0");
  require(cfg.settle_check_interval > 0, "run.settle_check_interval", cfg.settle_check_interval,
          "must be > 0");
  if (const auto stop = string("run.stop")) {
    if (*stop == "duration") cfg.stop = StopRule::Duration;
    else if (*stop == "settled") cfg.stop = StopRule::Settled;
    else fail(*find("run.stop"), "run.stop", "must be \"duration\" or \"settled\"");
  }

  set(cfg.trajectory_interval, quantity("output.trajectory_interval"));
  set(cfg.observables_interval, quantity("output.observables_interval"));
  require(cfg.trajectory_interval >= 0, "output.trajectory_interval", cfg.trajectory_interval,
          "must be >= 0 (0 = first and last frame only)");
  require(cfg.observables_interval >= 0, "output.observables_interval", cfg.observables_interval,
          "must be >= 0 (0 = none)");

  set(cfg.skin, quantity("neighbor.skin"));
  require(cfg.skin >= 0, "neighbor.skin", cfg.skin, "must be >= 0 (0 = automatic)");
  if (const auto every = integer("neighbor.sort_every")) {
    require(*every >= 1 && *every <= std::numeric_limits<int>::max(), "neighbor.sort_every",
            double(*every), "must be an integer >= 1");
    cfg.sort_every = static_cast<int>(*every);
  }
  set(cfg.inner_margin, quantity("analysis.inner_margin"));
  require(cfg.inner_margin >= 0, "analysis.inner_margin", cfg.inner_margin,
          "must be >= 0 (0 = automatic)");

  read_particles(cfg);

  if (cfg.damping_input == DampingInput::Gamma && cfg.effects.normal_damping && cfg.gamma_n > 0) {
    const double m_eff = cfg.mass_of(cfg.radius_min) / 2;
    const double critical = 2 * std::sqrt(m_eff * cfg.kn);
    const double zeta = cfg.gamma_n / critical;
    if (!(zeta < 1))
      fail_key("contact.gamma_n", fmt(cfg.gamma_n) + " kg/s",
               "overdamped contacts: damping ratio zeta = gamma_n / (2 sqrt(m_eff k_n)) = " +
                   fmt4(zeta) + " for the lightest pair (m_eff = m(R_min)/2 = " + fmt4(m_eff) +
                   " kg, k_n = " + fmt4(cfg.kn) + " N/m); zeta must be < 1, i.e. gamma_n < " +
                   fmt4(critical) + " kg/s" + light_particles_note(cfg, m_eff));
  }
  return cfg;
}

SceneConfig finish(Value root, const std::vector<std::string>& overrides, const std::string& origin,
                   const std::string& default_name, const std::string& source_path) {
  for (const auto& o : overrides) apply_override(root, o);
  return SceneReader(root, origin).read(default_name, source_path);
}

}  // namespace

SceneConfig load_scene(const std::string& path, const std::vector<std::string>& overrides) {
  if (!fs::is_regular_file(path)) throw SceneError("scene file '" + path + "' not found");
  std::vector<fs::path> stack;
  Value root = load_layers(path, stack);
  return finish(std::move(root), overrides, path, fs::path(path).stem().string(), path);
}

SceneConfig parse_scene(const std::string& toml_text, const std::string& origin,
                        const std::vector<std::string>& overrides) {
  std::vector<fs::path> stack;
  Value doc = parse_toml(toml_text, origin);
  Value root = resolve_includes(std::move(doc), fs::path(origin).parent_path(), stack, origin);
  return finish(std::move(root), overrides, origin, fs::path(origin).stem().string(), "");
}

std::vector<ParticleInit> read_particle_csv(const std::string& path) {
  std::vector<ParticleInit> out;
  for (const auto& row : read_csv_rows(path)) out.push_back(row.p);
  return out;
}

std::vector<ParticleInit> parse_particle_csv(const std::string& text, const std::string& origin) {
  std::vector<ParticleInit> out;
  for (const auto& row : parse_csv_rows(text, origin)) out.push_back(row.p);
  return out;
}

}  // namespace dempack
