// Wall times for progress lines and reports: "12.3 s" (or "12 s"), "4m05s", "2h07m";
// "?" for a time that is unknown (negative or not finite).
#pragma once

#include <cmath>
#include <cstdio>
#include <string>

namespace dempack {

inline std::string format_wall_time(double s, int decimals_below_a_minute) {
  if (!std::isfinite(s) || s < 0) return "?";
  char buf[48];
  if (s < 60) std::snprintf(buf, sizeof buf, "%.*f s", decimals_below_a_minute, s);
  else if (s < 3600) std::snprintf(buf, sizeof buf, "%dm%02ds", static_cast<int>(s) / 60, static_cast<int>(s) % 60);
  else std::snprintf(buf, sizeof buf, "%dh%02dm", static_cast<int>(s) / 3600, (static_cast<int>(s) / 60) % 60);
  return buf;
}

}  // namespace dempack
