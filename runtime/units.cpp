// Unit parser, see units.hpp. Hand-written scanner: a number, then factors of the
// unit expression; each factor contributes its dimension and power of ten times its
// exponent. The SI value is produced by a single correctly rounded conversion of the
// number text with the accumulated power of ten added to its exponent.
#include "runtime/units.hpp"

#include <array>
#include <cctype>
#include <charconv>
#include <cmath>
#include <numbers>
#include <optional>

#include "runtime/scene.hpp"

namespace dempack::units {
namespace {

struct Base {
  std::string_view symbol;
  Dim dim;
  int decimal_exponent;  // power of ten to the SI unit (g -> kg: -3)
  double factor;
};

constexpr std::array<Base, 8> kBases{{
    {"m", Length, 0, 1.0},
    {"s", Time, 0, 1.0},
    {"g", Mass, -3, 1.0},
    {"J", Energy, 0, 1.0},
    {"N", Force, 0, 1.0},
    {"Hz", {0, 0, -1}, 0, 1.0},
    {"rad", Dimensionless, 0, 1.0},
    {"deg", Dimensionless, 0, std::numbers::pi / 180.0},
}};

struct Prefix {
  std::string_view symbol;
  int decimal_exponent;
};

constexpr std::array<Prefix, 11> kPrefixes{{
    {"f", -15}, {"p", -12}, {"n", -9}, {"u", -6}, {"\xC2\xB5", -6}, {"\xCE\xBC", -6},
    {"m", -3}, {"c", -2}, {"k", 3}, {"M", 6}, {"G", 9},
}};

struct Named {
  Dim dim;
  std::string_view name;
  std::string_view example;
  std::string_view si;
};

constexpr std::array<Named, 12> kNamed{{
    {Dimensionless, "dimensionless number or angle", "rad", ""},
    {Length, "length", "um", "m"},
    {Mass, "mass", "kg", "kg"},
    {Time, "time", "ms", "s"},
    {Velocity, "velocity", "m/s", "m/s"},
    {Acceleration, "acceleration", "m/s^2", "m/s^2"},
    {AngularVelocity, "angular velocity", "rad/s", "1/s"},
    {Force, "force", "N", "N"},
    {Energy, "energy", "uJ", "J"},
    {Stiffness, "stiffness", "N/m", "N/m"},
    {Damping, "damping coefficient", "kg/s", "kg/s"},
    {ArealDensity, "areal density", "kg/m^2", "kg/m^2"},
}};

const Named* find_named(Dim d) {
  for (const auto& n : kNamed)
    if (n.dim == d) return &n;
  return nullptr;
}

[[noreturn]] void fail(const std::string& context, const std::string& problem) {
  throw SceneError(context + problem);
}

bool is_space(char c) { return c == ' ' || c == '\t'; }
bool is_digit(char c) { return c >= '0' && c <= '9'; }
bool is_symbol_byte(char c) {
  const auto u = static_cast<unsigned char>(c);
  return (u >= 'a' && u <= 'z') || (u >= 'A' && u <= 'Z') || u >= 0x80;
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && is_space(s.front())) s.remove_prefix(1);
  while (!s.empty() && is_space(s.back())) s.remove_suffix(1);
  return s;
}

std::optional<Base> resolve_symbol(std::string_view sym) {
  for (const auto& b : kBases)
    if (b.symbol == sym) return b;
  for (const auto& p : kPrefixes) {
    if (!sym.starts_with(p.symbol)) continue;
    const auto rest = sym.substr(p.symbol.size());
    for (const auto& b : kBases)
      if (b.symbol == rest)
        return Base{sym, b.dim, b.decimal_exponent + p.decimal_exponent, b.factor};
  }
  return std::nullopt;
}

Unit parse_unit_in(std::string_view expr, const std::string& context) {
  Unit u;
  std::size_t i = 0;
  int sign = 1;  // +1 after '*' (or at the start), -1 after '/'
  const auto skip_spaces = [&] {
    while (i < expr.size() && is_space(expr[i])) ++i;
  };
  while (true) {
    skip_spaces();
    if (i == expr.size()) fail(context, "unit '" + std::string(expr) + "' ends with an operator");
    const std::size_t start = i;
    std::optional<Base> base;
    if (expr[i] == '1' && (i + 1 == expr.size() || !is_digit(expr[i + 1]))) {
      ++i;
      base = Base{"1", Dimensionless, 0, 1.0};
    } else {
      while (i < expr.size() && is_symbol_byte(expr[i])) ++i;
      const auto sym = expr.substr(start, i - start);
      if (sym.empty())
        fail(context, "unexpected '" + std::string(1, expr[i]) + "' in unit '" +
                          std::string(expr) + "'");
      base = resolve_symbol(sym);
      if (!base)
        fail(context, "unknown unit '" + std::string(sym) +
                          "' (known: m s g J N Hz rad deg, with an optional prefix "
                          "f p n u m c k M G, e.g. um, ms, kg/s)");
    }
    int exponent = 1;
    if (i < expr.size() && expr[i] == '^') {
      ++i;
      const std::size_t e0 = i;
      if (i < expr.size() && (expr[i] == '-' || expr[i] == '+')) ++i;
      while (i < expr.size() && is_digit(expr[i])) ++i;
      std::string digits(expr.substr(e0, i - e0));
      if (!digits.empty() && digits[0] == '+') digits.erase(0, 1);
      const auto [p, ec] = std::from_chars(digits.data(), digits.data() + digits.size(), exponent);
      if (digits.empty() || ec != std::errc() || p != digits.data() + digits.size() ||
          std::abs(exponent) > 12)
        fail(context, "bad exponent in unit '" + std::string(expr) +
                          "' (write an integer, e.g. m^2 or s^-1)");
    }
    exponent *= sign;
    u.dim.L += base->dim.L * exponent;
    u.dim.M += base->dim.M * exponent;
    u.dim.T += base->dim.T * exponent;
    u.decimal_exponent += base->decimal_exponent * exponent;
    u.factor *= std::pow(base->factor, exponent);

    skip_spaces();
    if (i == expr.size()) return u;
    if (expr[i] == '*') {
      sign = 1;
    } else if (expr[i] == '/') {
      sign = -1;
    } else {
      fail(context, "expected '*' or '/' between the factors of unit '" + std::string(expr) + "'");
    }
    ++i;
  }
}

// The leading number of a quantity, split so that a power of ten can be added.
struct NumberText {
  std::string mantissa;  // sign, digits and decimal point, no '+'
  long exponent = 0;
  std::size_t length = 0;  // characters consumed
};

std::optional<NumberText> lex_number(std::string_view s) {
  NumberText n;
  std::size_t i = 0;
  if (i < s.size() && (s[i] == '+' || s[i] == '-')) {
    if (s[i] == '-') n.mantissa += '-';
    ++i;
  }
  std::size_t digits = 0;
  while (i < s.size() && is_digit(s[i])) n.mantissa += s[i++], ++digits;
  if (i < s.size() && s[i] == '.') {
    n.mantissa += s[i++];
    while (i < s.size() && is_digit(s[i])) n.mantissa += s[i++], ++digits;
  }
  if (digits == 0) return std::nullopt;
  if (i < s.size() && (s[i] == 'e' || s[i] == 'E')) {
    std::size_t j = i + 1;
    bool negative = false;
    if (j < s.size() && (s[j] == '+' || s[j] == '-')) negative = s[j++] == '-';
    const std::size_t d0 = j;
    while (j < s.size() && is_digit(s[j])) ++j;
    if (j > d0) {
      const auto [p, ec] = std::from_chars(s.data() + d0, s.data() + j, n.exponent);
      if (ec != std::errc() || p != s.data() + j) n.exponent = 100000;  // huge: out of range
      if (negative) n.exponent = -n.exponent;
      i = j;
    }
  }
  n.length = i;
  return n;
}

bool starts_non_finite(std::string_view s) {
  if (!s.empty() && (s[0] == '+' || s[0] == '-')) s.remove_prefix(1);
  if (s.size() < 3) return false;
  std::string head(s.substr(0, 3));
  for (auto& c : head) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return head == "inf" || head == "nan";
}

std::string article(std::string_view noun) {
  const bool vowel = !noun.empty() && std::string_view("aeiou").find(noun[0]) != std::string_view::npos;
  return vowel ? "an " : "a ";
}

}  // namespace

std::string dim_name(Dim d) {
  if (const auto* n = find_named(d)) return std::string(n->name);
  std::string out;
  const auto term = [&](std::string_view sym, int e) {
    if (e == 0) return;
    if (!out.empty()) out += ' ';
    out += sym;
    if (e != 1) {
      out += '^';
      out += std::to_string(e);
    }
  };
  term("m", d.L);
  term("kg", d.M);
  term("s", d.T);
  return out;
}

std::string si_unit(Dim d) {
  if (const auto* n = find_named(d)) return std::string(n->si);
  return dim_name(d);
}

std::string describe(Dim d) {
  if (d == Dimensionless) return "a plain number (or an angle in rad or deg)";
  if (const auto* n = find_named(d))
    return article(n->name) + std::string(n->name) + " such as " + std::string(n->example);
  return "a quantity of dimension " + dim_name(d);
}

Unit parse_unit(std::string_view expr, const std::string& what) {
  const std::string context = what + " = \"" + std::string(expr) + "\": ";
  if (trim(expr).empty()) fail(context, "empty unit");
  return parse_unit_in(trim(expr), context);
}

double parse_quantity(const std::string& text, Dim expected, const std::string& what) {
  const std::string context = what + " = \"" + text + "\": ";
  const auto s = trim(text);
  if (s.empty()) fail(context, "empty, expected " + describe(expected));
  if (starts_non_finite(s)) fail(context, "value is not finite");
  const auto number = lex_number(s);
  if (!number)
    fail(context, "expected a number followed by a unit, i.e. " + describe(expected) +
                      " (e.g. \"2 um\")");

  const auto unit_text = trim(s.substr(number->length));
  Unit unit;
  if (unit_text.empty()) {
    if (expected != Dimensionless) fail(context, "missing unit, expected " + describe(expected));
  } else {
    unit = parse_unit_in(unit_text, context);
  }
  if (unit.dim != expected) {
    const std::string has = unit.dim == Dimensionless
                                ? "is dimensionless"
                                : "has dimension " + dim_name(unit.dim);
    fail(context, "unit '" + std::string(unit_text) + "' " + has + ", expected " + describe(expected));
  }

  const long exponent = number->exponent + unit.decimal_exponent;
  const std::string si = number->mantissa + "e" + std::to_string(exponent);
  double value = 0;
  const auto [p, ec] = std::from_chars(si.data(), si.data() + si.size(), value);
  if (ec != std::errc() || p != si.data() + si.size())
    fail(context, "value is out of the range of a double");
  value *= unit.factor;
  if (!std::isfinite(value)) fail(context, "value is not finite");
  return value;
}

}  // namespace dempack::units
