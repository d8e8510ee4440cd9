#include "runtime/check.hpp"

#include <algorithm>
#include <cmath>
#include <iomanip>
#include <numbers>
#include <sstream>

namespace dempack {

namespace {
std::string fmt(double v, int prec = 3) {
  std::ostringstream o;
  o << std::setprecision(prec) << v;
  return o.str();
}
std::string pct(double v) { return fmt(100.0 * v, 3) + " %"; }
}  // namespace

double restitution_from_zeta(double zeta) {
  if (zeta <= 0.0) return 1.0;
  if (zeta >= 1.0) return 0.0;
  return std::exp(-zeta * std::numbers::pi / std::sqrt(1.0 - zeta * zeta));
}
double zeta_from_restitution(double e) {
  if (e >= 1.0) return 0.0;
  const double le = std::log(e);
  return -le / std::sqrt(std::numbers::pi * std::numbers::pi + le * le);
}

CheckReport check_scene(const SceneConfig& sc) {
  CheckReport r;
  double rmin = sc.radius_min, rmax = sc.radius_max;
  double total_mass = 0.0;
  if (!sc.explicit_particles.empty()) {
    rmin = rmax = sc.explicit_particles.front().r;
    for (const auto& p : sc.explicit_particles) {
      rmin = std::min(rmin, p.r);
      rmax = std::max(rmax, p.r);
      total_mass += sc.mass_of(p.r);
    }
  } else {
    // Expected mass of a radius uniform in [rmin, rmax] (placement favours small disks,
    // so this slightly overestimates the pile's weight: the safe side).
    const double mean_r2 = (rmin * rmin + rmin * rmax + rmax * rmax) / 3.0;
    total_mass = sc.count * sc.areal_density * std::numbers::pi * mean_r2;
  }
  const double mmin = sc.mass_of(rmin), mmax = sc.mass_of(rmax);
  r.mass_min = mmin;
  r.mass_max = mmax;
  const bool damping = sc.effects.normal_damping;
  const bool gamma_mode = sc.damping_input == DampingInput::Gamma;
  const double zeta_e = gamma_mode ? 0.0 : zeta_from_restitution(sc.restitution);
  auto zeta_of = [&](double meff) {
    if (!damping) return 0.0;
    return gamma_mode ? sc.gamma_n / (2.0 * std::sqrt(meff * sc.kn)) : zeta_e;
  };
  auto omega_of = [&](double meff) {
    const double z = zeta_of(meff);
    return std::sqrt(sc.kn / meff) * std::sqrt(std::max(0.0, 1.0 - z * z));
  };

  std::ostringstream dens;
  dens << fmt(sc.areal_density, 5) << " kg/m^2 (a 1 um disk weighs " << fmt(sc.mass_of(1e-6), 4) << " kg)";
  r.items.push_back({"areal density rho_A", dens.str(), ""});
  if (rmin == rmax) r.items.push_back({"particle mass", fmt(mmin, 4) + " kg", "R = " + fmt(rmin * 1e6) + " um"});
  else r.items.push_back({"particle masses", fmt(mmin, 4) + " .. " + fmt(mmax, 4) + " kg",
                          "R = " + fmt(rmin * 1e6) + " .. " + fmt(rmax * 1e6) + " um"});

  // Stability (SPEC 6): the lightest pair and the lightest particle on a wall.
  const double meff_pair = mmin / 2.0, meff_wall = mmin;
  const double om_pair = omega_of(meff_pair), om_wall = omega_of(meff_wall);
  r.omega_dt_pair = om_pair * sc.dt;
  r.omega_dt_wall = om_wall * sc.dt;
  r.omega_t_dt = std::sqrt(3.0 * sc.kt / meff_pair) * sc.dt;
  r.steps_per_contact = std::numbers::pi / r.omega_dt_pair;
  r.items.push_back({"Omega*dt, lightest pair", fmt(r.omega_dt_pair), "two R = " + fmt(rmin * 1e6) + " um disks; SPEC 6 requires <= 1"});
  r.items.push_back({"Omega*dt, lightest on a wall", fmt(r.omega_dt_wall), "requires <= 1"});
  r.items.push_back({"omega_t*dt, stuck tangential mode", fmt(r.omega_t_dt), "sqrt(3 k_t/m_eff) dt"});
  r.items.push_back({"steps per contact (lightest pair)", fmt(r.steps_per_contact), "T_c/dt = pi/(Omega dt)"});
  if (r.omega_dt_pair > 1.0 || r.omega_dt_wall > 1.0) {
    const double dt_max = 1.0 / std::max(om_pair, om_wall);
    const double run_time = sc.stop == StopRule::Duration ? sc.duration : sc.settle_max_time;
    std::ostringstream m;
    m << "run.dt = " << sc.dt << " s violates SPEC 6 (dt <= 1/Omega): Omega*dt = " << fmt(std::max(r.omega_dt_pair, r.omega_dt_wall))
      << " for the lightest contact (m(" << fmt(rmin * 1e6) << " um) = " << fmt(mmin, 4) << " kg, k_n = " << sc.kn
      << " N/m). dt would have to be <= " << fmt(dt_max) << " s, i.e. " << fmt(run_time / dt_max)
      << " steps for " << fmt(run_time * 1e3) << " ms.";
    if (sc.areal_density < 1e3)
      m << " This is the literal SI reading of the paper's density (rho = 100/pi kg/m^2): its particles are far"
           " too light for dt = 1 us; SPEC 7 reads the mass scale as m = 4 (R/1 um)^2 kg instead.";
    r.errors.push_back(m.str());
  }
  if (r.omega_t_dt > 1.0)
    r.errors.push_back("tangential spring: sqrt(3 k_t/m_eff) dt = " + fmt(r.omega_t_dt) +
                       " > 1 for the lightest pair: contact.kt is too stiff for run.dt");

  // Restitution.
  r.restitution_pair = restitution_from_zeta(zeta_of(meff_pair));
  r.restitution_wall = restitution_from_zeta(zeta_of(meff_wall));
  const double e_heavy = restitution_from_zeta(zeta_of(mmax / 2.0));
  r.items.push_back({"restitution", "pair " + fmt(r.restitution_pair, 6) + " .. " + fmt(e_heavy, 6) + ", wall " + fmt(r.restitution_wall, 6),
                     gamma_mode ? "from gamma_n (lightest .. heaviest pair)" : "set by contact.restitution"});

  // Settled pile: the bottom row carries the weight per unit width p = M g / W. A bottom
  // disk of radius R supports about p 2R: overlap/R = 2p/k_n on the floor, and that
  // divided by 2 cos 30 on each of the two contacts below a disk in a hexagonal pile.
  const bool pile = sc.effects.gravity && sc.gravity > 0.0 && sc.walls.bottom;
  if (pile) {
    const double p = total_mass * sc.gravity / sc.width;
    r.static_overlap_wall = 2.0 * p / sc.kn;
    r.static_overlap_pair = r.static_overlap_wall / (2.0 * std::cos(std::numbers::pi / 6.0));
    r.items.push_back({"settled pile, bottom overlap / R", "floor " + pct(r.static_overlap_wall) + ", pair " + pct(r.static_overlap_pair),
                       "weight per width " + fmt(p) + " N/m"});
    if (r.static_overlap_wall > 0.5) {
      std::ostringstream m;
      m << "the settled pile would tunnel through the floor: its weight (" << fmt(total_mass * sc.gravity) << " N on "
        << fmt(sc.width * 1e6) << " um) presses the bottom disks " << pct(r.static_overlap_wall)
        << " of their radius into the floor (k_n = " << sc.kn << " N/m). A suddenly applied load overshoots to twice"
        << " the static overlap, so it must stay below 50 % of R. Lower the mass scale or raise k_n"
        << " (SPEC 7: reading the density per um^2, c = 100, loses most disks through the floor).";
      r.errors.push_back(m.str());
    }
    // Impact: a disk falling the height of the box.
    const double v = std::sqrt(2.0 * sc.gravity * sc.height);
    const double eq = v * std::sqrt(meff_pair / sc.kn) / rmin;
    const double meff_ls = mmin * mmax / (mmin + mmax);
    const double ls = v * std::sqrt(meff_ls / sc.kn) / rmin;
    const double wall = v * std::sqrt(mmin / sc.kn) / rmin;
    r.impact_overlap = std::max({eq, ls, wall});
    std::string val = "equal small pair " + pct(eq) + ", small on wall " + pct(wall);
    if (rmax > rmin) val += ", large on small " + pct(ls);
    r.items.push_back({"impact overlap / R (fall from the lid)", val,
                       "two-body estimate, v = sqrt(2 g H) = " + fmt(v) +
                           " m/s; a column or cluster landing on a small disk presses it deeper"});
    if (r.impact_overlap > 0.5 * sc.max_overlap_fraction)
      r.warnings.push_back("two-body impact overlaps reach " + pct(r.impact_overlap) +
                           " of the smaller radius, and multi-body impacts go deeper: the overlap guard (run.max_overlap_fraction = " +
                           pct(sc.max_overlap_fraction) + ") may stop the run");
  }

  // Attraction: peak force at (sigma/d)^6 = 7/26, relative to the weight.
  if (sc.effects.attraction && sc.epsilon_min != 0.0) {
    const double eps = std::fabs(sc.epsilon_min);
    auto peak = [&](double rsum) {
      const double sigma = std::pow(2.0, -1.0 / 6.0) * rsum;
      const double x6 = 7.0 / 26.0;
      const double dstar = sigma / std::pow(x6, 1.0 / 6.0);
      return 24.0 * eps * x6 * (2.0 * x6 - 1.0) / dstar;  // negative of the attractive force: magnitude below
    };
    const double g = sc.gravity > 0.0 ? sc.gravity : 9.81;
    const double small = std::fabs(peak(2.0 * rmin)) / (mmin * g);
    const double large = std::fabs(peak(2.0 * rmax)) / (mmax * g);
    r.attraction_to_weight = std::max(small, large);
    std::string val = pct(small) + " of the weight (two R = " + fmt(rmin * 1e6) + " um)";
    if (rmax > rmin) val += ", " + pct(large) + " (two R = " + fmt(rmax * 1e6) + " um)";
    r.items.push_back({"peak attraction / weight", val, "stiffness at the minimum 72 eps/(R_i+R_j)^2 = " +
                                                            fmt(72.0 * eps / (4.0 * rmin * rmin)) + " N/m"});
  } else {
    r.items.push_back({"attraction", "off", ""});
  }
  return r;
}

std::string format_check(const SceneConfig& sc, const CheckReport& r) {
  std::ostringstream o;
  o << "scene " << sc.name << (sc.source_path.empty() ? "" : " (" + sc.source_path + ")") << ": N = " << sc.count
    << ", box " << sc.width * 1e6 << " x " << sc.height * 1e6 << " um, dt = " << sc.dt << " s\n";
  std::size_t w = 0;
  for (const auto& it : r.items) w = std::max(w, it.label.size());
  for (const auto& it : r.items) {
    o << "  " << std::left << std::setw(static_cast<int>(w)) << it.label << "  " << it.value;
    if (!it.note.empty()) o << "   [" << it.note << "]";
    o << '\n';
  }
  for (const auto& m : r.warnings) o << "warning: " << m << '\n';
  for (const auto& m : r.errors) o << "refused: " << m << '\n';
  o << (r.ok() ? "check passed\n" : "check FAILED\n");
  return o.str();
}

}  // namespace dempack
