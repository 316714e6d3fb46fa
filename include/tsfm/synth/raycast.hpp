// Ray casting against the synthetic world's analytic primitives. A pixel (u, v) of a camera with
// intrinsics K and camera-to-world pose [R | c] casts the ray c + t·R·K⁻¹[u, v, 1]ᵀ, so the hit
// parameter t is the depth Z along the optical axis.
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

#include "scene.hpp"

namespace tsfm::synth {

struct Hit {
  double t = 0;
  Vec3 p, n;  // point, unit normal facing the ray
  int mat = -1;
  double u = 0, v = 0;  // surface coordinates, m (v up where the surface is vertical)
};

namespace detail {
// Slab test of the ray o + t·d (inv = 1 / d per axis): the entry t of an exterior box, the exit t
// of an interior one, or +inf.
inline double box_t(const Box& b, const Vec3& o, const Vec3& inv) {
  const double x1 = (b.lo.x() - o.x()) * inv.x(), x2 = (b.hi.x() - o.x()) * inv.x();
  const double y1 = (b.lo.y() - o.y()) * inv.y(), y2 = (b.hi.y() - o.y()) * inv.y();
  const double z1 = (b.lo.z() - o.z()) * inv.z(), z2 = (b.hi.z() - o.z()) * inv.z();
  const double tn = std::max(std::max(std::min(x1, x2), std::min(y1, y2)), std::min(z1, z2));
  const double tf = std::min(std::min(std::max(x1, x2), std::max(y1, y2)), std::max(z1, z2));
  const double t = b.interior ? tf : tn;
  return tn <= tf && t > 1e-6 ? t : std::numeric_limits<double>::infinity();
}

// The same test in float on the scene's packed slabs (lo.xyz, hi.xyz) of an exterior box: the
// grid walk's inner loop. The winner's t is recomputed in double.
inline float box_t_fast(const float* s, const float* o, const float* inv) {
  const float x1 = (s[0] - o[0]) * inv[0], x2 = (s[3] - o[0]) * inv[0];
  const float y1 = (s[1] - o[1]) * inv[1], y2 = (s[4] - o[1]) * inv[1];
  const float z1 = (s[2] - o[2]) * inv[2], z2 = (s[5] - o[2]) * inv[2];
  const float tn = std::max(std::max(std::min(x1, x2), std::min(y1, y2)), std::min(z1, z2));
  const float tf = std::min(std::min(std::max(x1, x2), std::max(y1, y2)), std::max(z1, z2));
  return tn <= tf && tn > 1e-5f ? tn : std::numeric_limits<float>::infinity();
}

// The side of a vertical cylinder, or one of its caps (part 1 top, 2 bottom).
inline double cylinder_t(const Cylinder& c, const Vec3& o, const Vec3& d, int& part) {
  double best = std::numeric_limits<double>::infinity();
  const double ox = o.x() - c.x, oz = o.z() - c.z;
  const double A = d.x() * d.x() + d.z() * d.z(), B = ox * d.x() + oz * d.z(),
               C = ox * ox + oz * oz - c.r * c.r;
  const double disc = B * B - A * C;
  if (disc < 0 || A < 1e-18) return best;
  const double t = (-B - std::sqrt(disc)) / A;
  if (t > 1e-6) {
    const double y = o.y() + t * d.y();
    if (y >= c.y_top && y <= c.y_bottom) best = t, part = 0;
  }
  if (std::abs(d.y()) > 1e-12)
    for (const double yc : {c.y_top, c.y_bottom}) {
      const double tc = (yc - o.y()) / d.y();
      if (tc <= 1e-6 || tc >= best) continue;
      const double x = ox + tc * d.x(), z = oz + tc * d.z();
      if (x * x + z * z <= c.r * c.r) best = tc, part = yc == c.y_top ? 1 : 2;
    }
  return best;
}
}  // namespace detail

// The nearest hit of the ray o + t·d (t > 0), or false for the sky. The grid is walked cell by
// cell (Amanatides-Woo) from the ray's entry; the walk stops once the best hit lies in the cells
// already visited.
inline bool trace(const Scene& sc, const Vec3& o, const Vec3& d, Hit& h) {
  Vec3 dd = d;
  for (int a = 0; a < 3; ++a)
    if (std::abs(dd(a)) < 1e-12) dd(a) = 1e-12;
  const Vec3 inv = dd.cwiseInverse();
  double best = std::numeric_limits<double>::infinity();
  int box = -1, cyl = -1, part = 0;
  for (int id : sc.global_boxes) {
    const double t = detail::box_t(sc.boxes[static_cast<std::size_t>(id)], o, inv);
    if (t < best) best = t, box = id;
  }
  if (sc.grid_nx > 0) {
    const float of[3] = {float(o.x()), float(o.y()), float(o.z())};
    const float invf[3] = {float(inv.x()), float(inv.y()), float(inv.z())};
    float bestf = static_cast<float>(best);
    const double gx1 = sc.grid_x0 + sc.grid_nx * sc.cell_x,
                 gz1 = sc.grid_z0 + sc.grid_nz * sc.cell_z;
    const double ax = (sc.grid_x0 - o.x()) * inv.x(), bx = (gx1 - o.x()) * inv.x();
    const double az = (sc.grid_z0 - o.z()) * inv.z(), bz = (gz1 - o.z()) * inv.z();
    const double t0 = std::max({0.0, std::min(ax, bx), std::min(az, bz)});
    const double t1 = std::min(std::max(ax, bx), std::max(az, bz));
    if (t0 <= t1 && t0 < best) {
      const double px = o.x() + t0 * dd.x(), pz = o.z() + t0 * dd.z();
      int i = std::clamp(static_cast<int>(std::floor((px - sc.grid_x0) / sc.cell_x)), 0,
                         sc.grid_nx - 1);
      int k = std::clamp(static_cast<int>(std::floor((pz - sc.grid_z0) / sc.cell_z)), 0,
                         sc.grid_nz - 1);
      const int si = dd.x() > 0 ? 1 : -1, sk = dd.z() > 0 ? 1 : -1;
      double tx = (sc.grid_x0 + (i + (si > 0)) * sc.cell_x - o.x()) * inv.x();
      double tz = (sc.grid_z0 + (k + (sk > 0)) * sc.cell_z - o.z()) * inv.z();
      const double dx = sc.cell_x * std::abs(inv.x()), dz = sc.cell_z * std::abs(inv.z());
      while (true) {
        const std::size_t c = static_cast<std::size_t>(k) * sc.grid_nx + i;
        for (std::uint32_t j = sc.grid_start[c]; j < sc.grid_start[c + 1]; ++j) {
          const int item = sc.grid_items[j];
          if (item >= 0) {
            const float t =
                detail::box_t_fast(&sc.box_slabs[static_cast<std::size_t>(item) * 6], of, invf);
            if (t < bestf) bestf = t, best = t, box = item, cyl = -1;
          } else {
            int p = 0;
            const double t =
                detail::cylinder_t(sc.cylinders[static_cast<std::size_t>(~item)], o, dd, p);
            if (t < best) best = t, bestf = static_cast<float>(t), cyl = ~item, part = p, box = -1;
          }
        }
        const double exit = std::min(tx, tz);
        if (best <= exit || exit >= t1) break;
        if (tx < tz) {
          i += si;
          tx += dx;
          if (i < 0 || i >= sc.grid_nx) break;
        } else {
          k += sk;
          tz += dz;
          if (k < 0 || k >= sc.grid_nz) break;
        }
      }
    }
  }
  if (box < 0 && cyl < 0) return false;
  if (box >= 0) {  // the winner's t again, in double; a ray grazing an edge can hit in float and
                   // miss in double (by the rounding, which the instruction set changes): it keeps
                   // the float t, a point on that edge
    const double t = detail::box_t(sc.boxes[static_cast<std::size_t>(box)], o, inv);
    if (t < std::numeric_limits<double>::infinity()) best = t;
  }
  h.t = best;
  h.p = o + best * d;
  if (cyl >= 0) {
    const Cylinder& c = sc.cylinders[static_cast<std::size_t>(cyl)];
    if (part == 0) {
      h.n = Vec3(h.p.x() - c.x, 0, h.p.z() - c.z) / c.r;
      h.u = std::atan2(h.n.z(), h.n.x()) * c.r;
      h.v = -h.p.y();
      h.mat = c.mat_side;
    } else {
      h.n = Vec3(0, part == 1 ? -1 : 1, 0);
      h.u = h.p.x();
      h.v = h.p.z();
      h.mat = c.mat_cap;
    }
    return true;
  }
  // The face: the slab that bounds t (entry for an exterior box, exit for an interior one).
  const Box& b = sc.boxes[static_cast<std::size_t>(box)];
  int axis = 0;
  double gapmin = 1e300;
  for (int a = 0; a < 3; ++a) {
    const double t1 = (b.lo(a) - o(a)) * inv(a), t2 = (b.hi(a) - o(a)) * inv(a);
    const double ta = b.interior ? std::max(t1, t2) : std::min(t1, t2);
    if (std::abs(ta - best) < gapmin) gapmin = std::abs(ta - best), axis = a;
  }
  const bool positive = b.interior ? dd(axis) > 0 : dd(axis) < 0;  // the face's outward side
  h.n = Vec3::Zero();
  h.n(axis) = (positive ? 1.0 : -1.0) * (b.interior ? -1.0 : 1.0);
  h.mat = b.mat[static_cast<std::size_t>(2 * axis + (positive ? 1 : 0))];
  if (axis == 0)
    h.u = h.p.z(), h.v = -h.p.y();
  else if (axis == 1)
    h.u = h.p.x(), h.v = h.p.z();
  else
    h.u = h.p.x(), h.v = -h.p.y();
  return true;
}

}  // namespace tsfm::synth
