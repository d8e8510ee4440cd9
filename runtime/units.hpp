// Physical quantities in scene files: "<number> <unit>" -> SI value.
//
// A unit expression is a chain of factors joined by '*' or '/', read left to right
// ("kg/m/s" = kg m^-1 s^-1). A factor is an optional SI prefix (f p n u µ m c k M G),
// a base symbol (m s g J N Hz rad deg) and an optional integer exponent ("^2", "^-1");
// "1" is accepted as a factor so that "1/s" works. An exact base symbol wins over a
// prefix reading, so "m" is metre, "ms" millisecond, "mm" millimetre and "kg" kilogram.
// The dimension is tracked as exponents of length, mass and time; radians and degrees
// are dimensionless. Decimal scale factors are folded into the number's exponent
// before it is converted, so "1 us" is exactly the double nearest 1e-6.
#pragma once

#include <string>
#include <string_view>

namespace dempack::units {

struct Dim {
  int L = 0, M = 0, T = 0;  // exponents of metre, kilogram, second
  friend bool operator==(const Dim&, const Dim&) = default;
};

inline constexpr Dim Dimensionless{0, 0, 0};
inline constexpr Dim Angle{0, 0, 0};
inline constexpr Dim Length{1, 0, 0};
inline constexpr Dim Mass{0, 1, 0};
inline constexpr Dim Time{0, 0, 1};
inline constexpr Dim Velocity{1, 0, -1};
inline constexpr Dim Acceleration{1, 0, -2};
inline constexpr Dim AngularVelocity{0, 0, -1};
inline constexpr Dim Force{1, 1, -2};
inline constexpr Dim Energy{2, 1, -2};
inline constexpr Dim Stiffness{0, 1, -2};  // N/m
inline constexpr Dim Damping{0, 1, -1};    // kg/s
inline constexpr Dim ArealDensity{-2, 1, 0};

// A parsed unit: SI value = number * 10^decimal_exponent * factor.
struct Unit {
  Dim dim;
  int decimal_exponent = 0;
  double factor = 1.0;  // non-decimal part (degrees: pi/180)
};

// Parses a unit expression such as "kg/m^2"; throws SceneError naming `what`.
Unit parse_unit(std::string_view expr, const std::string& what);

// Parses "<number> <unit>" (the space is optional) into SI, checking that the unit has
// dimension `expected`. A dimensionless quantity may omit the unit. Throws SceneError
// with a message naming `what` (the key), the text and the expected unit.
double parse_quantity(const std::string& text, Dim expected, const std::string& what);

// "a stiffness such as N/m", "a length such as um", ... (for messages).
std::string describe(Dim d);
// The SI unit of a dimension: "m", "N/m", "kg/s", "kg/m^2", else "m^a kg^b s^c".
std::string si_unit(Dim d);
// "length", "stiffness", or "m^-1 kg s^-2" for dimensions without a name.
std::string dim_name(Dim d);

}  // namespace dempack::units
