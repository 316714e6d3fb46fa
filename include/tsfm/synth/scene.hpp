// The synthetic world's scenes: analytic primitives (axis-aligned boxes, seen from outside or, for
// a room, from inside; vertical cylinders) with procedural materials, lamps, and a uniform grid
// over the ground plane (x, z) that lets a ray test only the primitives of the cells it crosses,
// nearest first. Builders make
// indoor rooms and corridors (3-10 m: walls, floor, ceiling, furniture, radiators, people, lamps)
// and outdoor streets (facades, road, sidewalks, poles with street lights, parked cars, people,
// out to 80 m and beyond). Each builder also says where a camera may move (Path).
//
// World frame: x right, y down (gravity), z forward, so a camera looking along +z with image y
// down is the identity rotation. The floor or ground is y = 0; a height h is y = -h.
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "../core/rng.hpp"

namespace tsfm::synth {

using Vec3 = Eigen::Vector3d;

enum class SceneKind { Room, Corridor, Street };

// How a surface looks (procedural, texture.hpp) in visible light.
enum class Pattern {
  Plaster,
  Tiles,
  Wood,
  Cardboard,
  Fabric,
  Metal,
  CeilingPanels,
  Bricks,
  Facade,
  Asphalt,
  Paving,
  CarPaint,
  Glass,
  Lamp,
  Screen
};

struct Material {
  Pattern pattern = Pattern::Plaster;
  Vec3 color_a{0.6, 0.6, 0.6}, color_b{0.3, 0.3, 0.3};  // linear albedo
  double scale = 4;                                     // pattern cells per metre
  // Temperature: ambient + offset + amp · smooth noise of wavelength `wavelength` metres.
  double temp_offset = 0, temp_amp = 1.5, wavelength = 2.5;
  // A hot object: hot_c > 0 is its temperature; with hot_axis >= 0 only the part beyond a smooth
  // ramp from hot_from to hot_to along that world axis is hot (a car's engine end).
  double hot_c = 0;
  int hot_axis = -1;
  double hot_from = 0, hot_to = 0;
  double emission = 0;  // visible self-emission (lamps, screens, lit windows), relative
  std::uint32_t seed = 0;
};

// Faces are numbered by outward normal: 0 -x, 1 +x, 2 -y (top), 3 +y (bottom), 4 -z, 5 +z.
struct Box {
  Vec3 lo, hi;
  std::array<int, 6> mat{};
  bool interior = false;  // a room seen from inside: the far wall is hit
};

// A vertical cylinder, axis at (x, z), from y_top (higher, smaller y) to y_bottom.
struct Cylinder {
  double x = 0, z = 0, r = 0.1, y_top = -1, y_bottom = 0;
  int mat_side = 0, mat_cap = 0;
};

struct Lamp {
  Vec3 pos;
  Vec3 color{1, 1, 1};
  double power = 1;  // irradiance at 1 m, before exposure
  double phase = 0;  // for varying lighting
};

// Where the camera may go. Loop: an ellipse (center, rx, rz) in a room; Line: along +z from z0,
// around x.
struct Path {
  enum class Kind { Loop, Line } kind = Kind::Loop;
  Vec3 center{0, 0, 0};
  double rx = 1, rz = 1;
  double x = 0, z0 = 0, lateral = 0.1;
  double height = 1.5;  // camera height above the floor, m
};

struct Scene {
  SceneKind kind = SceneKind::Room;
  bool outdoor = false;
  double ambient_c = 22;   // air temperature, °C
  double sky_c = -25;      // apparent sky temperature, °C
  double sun_heating = 0;  // °C added to faces turned to the sun (outdoors by day)
  // Amplitude (°C) of fine surface heterogeneity on every material: two octaves of value noise of
  // 0.5 m and 0.2 m wavelength (moisture, studs, wear, uneven heating). 0: only the smooth
  // metre-scale fields, which leave large surfaces nearly uniform to the camera.
  double thermal_detail = 0;
  Vec3 sun_dir{0.4, -0.8, 0.45};  // towards the sun (y down: up is -y), unit
  std::vector<Material> materials;
  std::vector<Box> boxes;
  std::vector<Cylinder> cylinders;
  std::vector<Lamp> lamps;
  Path path;
  double path_length = 10;  // how far along the path the builder left room for, m

  // A uniform grid over (x, z): cell (i, k) covers [grid_x0 + i·cell_x, ...) x [grid_z0 + k·cell_z,
  // ...) and lists the primitives whose footprint overlaps it (CSR: cell c holds grid_items
  // [grid_start[c], grid_start[c + 1]); an item is a box id, or ~id for a cylinder).
  double grid_x0 = 0, grid_z0 = 0, cell_x = 1, cell_z = 1;
  int grid_nx = 0, grid_nz = 0;
  std::vector<int> global_boxes;  // tested by every ray (rooms, ground)
  std::vector<std::uint32_t> grid_start;
  std::vector<int> grid_items;
  std::vector<float> box_slabs;  // per box lo.xyz, hi.xyz in float, for the ray tests

  int add(const Material& m) {
    materials.push_back(m);
    materials.back().seed = static_cast<std::uint32_t>(materials.size() * 7919u + 17u);
    return static_cast<int>(materials.size()) - 1;
  }
  void add_box(const Vec3& lo, const Vec3& hi, int mat) {
    add_box(lo, hi, {mat, mat, mat, mat, mat, mat});
  }
  void add_box(const Vec3& lo, const Vec3& hi, const std::array<int, 6>& mat,
               bool interior = false) {
    boxes.push_back({lo.cwiseMin(hi), lo.cwiseMax(hi), mat, interior});
  }
  void add_cylinder(double x, double z, double r, double height, int side, int cap,
                    double base = 0) {
    cylinders.push_back({x, z, r, base - height, base, side, cap});
  }

  // Bins the primitives into a grid of `cell` metres; boxes longer than `global_len` along x or z,
  // and interior boxes, are tested by every ray instead.
  void build_grid(double cell, double global_len = 40) {
    const auto is_global = [&](const Box& b) {
      return b.interior || b.hi.x() - b.lo.x() > global_len || b.hi.z() - b.lo.z() > global_len;
    };
    double x0 = 1e300, x1 = -1e300, z0 = 1e300, z1 = -1e300;
    global_boxes.clear();
    const auto extend = [&](double a0, double a1, double b0, double b1) {
      x0 = std::min(x0, a0), x1 = std::max(x1, a1), z0 = std::min(z0, b0), z1 = std::max(z1, b1);
    };
    for (std::size_t i = 0; i < boxes.size(); ++i) {
      if (is_global(boxes[i])) {
        global_boxes.push_back(static_cast<int>(i));
        continue;
      }
      extend(boxes[i].lo.x(), boxes[i].hi.x(), boxes[i].lo.z(), boxes[i].hi.z());
    }
    for (const Cylinder& c : cylinders) extend(c.x - c.r, c.x + c.r, c.z - c.r, c.z + c.r);
    grid_nx = grid_nz = 0;
    grid_start.assign(1, 0);
    grid_items.clear();
    box_slabs.clear();
    for (const Box& b : boxes)
      for (const Vec3* v : {&b.lo, &b.hi})
        for (int a = 0; a < 3; ++a) box_slabs.push_back(static_cast<float>((*v)(a)));
    if (x1 < x0) return;
    cell_x = cell_z = cell;
    grid_x0 = x0 - 1e-3, grid_z0 = z0 - 1e-3;
    grid_nx = static_cast<int>(std::ceil((x1 - grid_x0) / cell)) + 1;
    grid_nz = static_cast<int>(std::ceil((z1 - grid_z0) / cell)) + 1;
    std::vector<std::vector<int>> cells(static_cast<std::size_t>(grid_nx) * grid_nz);
    const auto insert = [&](double a0, double a1, double b0, double b1, int item) {
      const int i0 = std::max(0, static_cast<int>(std::floor((a0 - grid_x0) / cell_x)));
      const int i1 = std::min(grid_nx - 1, static_cast<int>(std::floor((a1 - grid_x0) / cell_x)));
      const int k0 = std::max(0, static_cast<int>(std::floor((b0 - grid_z0) / cell_z)));
      const int k1 = std::min(grid_nz - 1, static_cast<int>(std::floor((b1 - grid_z0) / cell_z)));
      for (int k = k0; k <= k1; ++k)
        for (int i = i0; i <= i1; ++i)
          cells[static_cast<std::size_t>(k) * grid_nx + i].push_back(item);
    };
    for (std::size_t i = 0; i < boxes.size(); ++i)
      if (!is_global(boxes[i]))
        insert(boxes[i].lo.x(), boxes[i].hi.x(), boxes[i].lo.z(), boxes[i].hi.z(),
               static_cast<int>(i));
    for (std::size_t i = 0; i < cylinders.size(); ++i) {
      const Cylinder& c = cylinders[i];
      insert(c.x - c.r, c.x + c.r, c.z - c.r, c.z + c.r, ~static_cast<int>(i));
    }
    for (const auto& c : cells) {
      grid_items.insert(grid_items.end(), c.begin(), c.end());
      grid_start.push_back(static_cast<std::uint32_t>(grid_items.size()));
    }
    box_slabs.clear();
    for (const Box& b : boxes)
      for (const Vec3* v : {&b.lo, &b.hi})
        for (int a = 0; a < 3; ++a) box_slabs.push_back(static_cast<float>((*v)(a)));
  }
};

namespace detail {
inline Vec3 rgb(double r, double g, double b) { return {r, g, b}; }
inline Vec3 jitter(Rng& rng, const Vec3& c, double amount) {
  return (c * (1 + amount * (2 * rng.uniform() - 1))).cwiseMax(0.02).cwiseMin(0.95);
}
inline Vec3 pick(Rng& rng, std::initializer_list<Vec3> cs) {
  return *(cs.begin() + static_cast<std::ptrdiff_t>(rng.below(cs.size())));
}

// Materials an indoor scene draws from.
struct IndoorPalette {
  int wall, wall_accent, floor, ceiling, wood, cardboard, metal, fabric, radiator, person, screen,
      lamp, door, pc;
};

inline IndoorPalette indoor_palette(Scene& s, Rng& rng, bool lights_on) {
  IndoorPalette p{};
  Material m;
  m.pattern = Pattern::Plaster;
  m.color_a = jitter(
      rng, pick(rng, {rgb(0.70, 0.66, 0.58), rgb(0.62, 0.68, 0.70), rgb(0.72, 0.70, 0.66)}), 0.1);
  m.color_b = m.color_a * 0.72;
  m.scale = 6;
  m.temp_offset = rng.uniform(-0.5, 0.5);
  m.temp_amp = rng.uniform(1.5, 3.0);
  m.wavelength = 3;
  p.wall = s.add(m);
  m.pattern = Pattern::Bricks;
  m.color_a = jitter(rng, rgb(0.45, 0.22, 0.14), 0.15);
  m.color_b = rgb(0.55, 0.53, 0.50);
  m.scale = 14;
  m.temp_offset = rng.uniform(-1.5, -0.5);  // an outer wall, a little colder
  p.wall_accent = s.add(m);
  m = Material{};
  m.pattern = rng.uniform() < 0.5 ? Pattern::Tiles : Pattern::Wood;
  m.color_a = m.pattern == Pattern::Tiles ? jitter(rng, rgb(0.55, 0.52, 0.48), 0.2)
                                          : jitter(rng, rgb(0.45, 0.28, 0.14), 0.15);
  m.color_b = m.color_a * 0.6;
  m.scale = m.pattern == Pattern::Tiles ? rng.uniform(1.8, 3.2) : 5;
  m.temp_offset = rng.uniform(-1.5, -0.5);
  m.temp_amp = rng.uniform(1.0, 2.0);
  p.floor = s.add(m);
  m = Material{};
  m.pattern = Pattern::CeilingPanels;
  m.color_a = rgb(0.78, 0.78, 0.76);
  m.color_b = rgb(0.55, 0.55, 0.55);
  m.scale = 1.6;
  m.temp_offset = rng.uniform(1.0, 2.0);
  m.temp_amp = 1.0;
  p.ceiling = s.add(m);
  m = Material{};
  m.pattern = Pattern::Wood;
  m.color_a = jitter(
      rng, pick(rng, {rgb(0.50, 0.32, 0.17), rgb(0.35, 0.22, 0.12), rgb(0.62, 0.48, 0.30)}), 0.1);
  m.color_b = m.color_a * 0.55;
  m.scale = 7;
  m.temp_offset = rng.uniform(-0.8, 0.3);
  p.wood = s.add(m);
  m.pattern = Pattern::Cardboard;
  m.color_a = jitter(rng, rgb(0.52, 0.38, 0.22), 0.1);
  m.color_b = rgb(0.75, 0.72, 0.60);
  m.scale = 3;
  p.cardboard = s.add(m);
  m.pattern = Pattern::Metal;
  m.color_a = jitter(
      rng, pick(rng, {rgb(0.55, 0.57, 0.60), rgb(0.20, 0.30, 0.45), rgb(0.55, 0.12, 0.10)}), 0.1);
  m.color_b = m.color_a * 0.7;
  m.scale = 10;
  m.temp_offset = rng.uniform(-1.0, 0.0);
  p.metal = s.add(m);
  m.pattern = Pattern::Fabric;
  m.color_a = jitter(
      rng, pick(rng, {rgb(0.20, 0.28, 0.50), rgb(0.45, 0.12, 0.12), rgb(0.25, 0.40, 0.25)}), 0.15);
  m.color_b = m.color_a * 0.6;
  m.scale = 60;
  m.temp_offset = rng.uniform(0.0, 1.0);
  p.fabric = s.add(m);
  m = Material{};
  m.pattern = Pattern::Metal;
  m.color_a = rgb(0.85, 0.85, 0.82);
  m.color_b = rgb(0.6, 0.6, 0.6);
  m.scale = 12;
  m.hot_c = rng.uniform(40, 45);
  p.radiator = s.add(m);
  m = Material{};
  m.pattern = Pattern::Fabric;
  m.color_a = jitter(
      rng, pick(rng, {rgb(0.15, 0.20, 0.35), rgb(0.50, 0.45, 0.40), rgb(0.10, 0.10, 0.10)}), 0.2);
  m.color_b = jitter(rng, rgb(0.6, 0.45, 0.35), 0.2);
  m.scale = 40;
  m.hot_c = rng.uniform(35, 37);
  p.person = s.add(m);
  m = Material{};
  m.pattern = Pattern::Screen;
  m.color_a = rgb(0.05, 0.05, 0.06);
  m.color_b = rgb(0.3, 0.5, 0.9);
  m.scale = 20;
  m.hot_c = rng.uniform(35, 39);
  m.emission = 0.25;
  p.screen = s.add(m);
  m = Material{};
  m.pattern = Pattern::Lamp;
  m.color_a = rgb(0.9, 0.9, 0.88);
  m.color_b = rgb(0.6, 0.6, 0.6);
  m.scale = 8;
  m.hot_c = rng.uniform(36, 42);
  if (!lights_on) m.hot_c = 0, m.temp_offset = 1.5;  // switched off long ago
  m.emission = 1.0;
  p.lamp = s.add(m);
  m = Material{};
  m.pattern = Pattern::Wood;
  m.color_a = jitter(
      rng, pick(rng, {rgb(0.55, 0.40, 0.25), rgb(0.30, 0.20, 0.15), rgb(0.60, 0.60, 0.58)}), 0.1);
  m.color_b = m.color_a * 0.6;
  m.scale = 9;
  m.temp_offset = rng.uniform(-1.0, 0.5);
  p.door = s.add(m);
  m = Material{};
  m.pattern = Pattern::Metal;
  m.color_a = rgb(0.12, 0.12, 0.13);
  m.color_b = rgb(0.25, 0.25, 0.27);
  m.scale = 15;
  m.hot_c = rng.uniform(35, 38);
  p.pc = s.add(m);
  return p;
}

// A piece of furniture against the wall: a box of footprint (w along the wall, d deep) at
// position `along` on wall `side` (0 -x, 1 +x, 2 -z, 3 +z) of the free rectangle [x0, x1] x [z0,
// z1].
inline void against_wall(Scene& s, int side, double along, double w, double d, double h, double x0,
                         double x1, double z0, double z1, int mat, double lift = 0) {
  Vec3 lo, hi;
  switch (side) {
    case 0: lo = {x0, -h - lift, along}, hi = {x0 + d, -lift, along + w}; break;
    case 1: lo = {x1 - d, -h - lift, along}, hi = {x1, -lift, along + w}; break;
    case 2: lo = {along, -h - lift, z0}, hi = {along + w, -lift, z0 + d}; break;
    default: lo = {along, -h - lift, z1 - d}, hi = {along + w, -lift, z1}; break;
  }
  s.add_box(lo, hi, mat);
}
}  // namespace detail

// A room W x D x H (4.5-9.5 m by 5-10 m) with furniture along the walls, a radiator, a person,
// a desk with a computer, and ceiling lamps (warm when lit); the camera loops around the middle.
inline Scene make_room(std::uint64_t seed, bool lights_on = true) {
  Rng rng(seed);
  Scene s;
  s.kind = SceneKind::Room;
  s.ambient_c = rng.uniform(20, 24);
  const double W = rng.uniform(4.5, 9.5), D = rng.uniform(5, 10), H = rng.uniform(2.6, 3.2);
  const double x0 = -W / 2, x1 = W / 2, z0 = -D / 2, z1 = D / 2;
  const detail::IndoorPalette p = detail::indoor_palette(s, rng, lights_on);
  const int accent = static_cast<int>(rng.below(4));
  std::array<int, 6> room{p.wall, p.wall, p.ceiling, p.floor, p.wall, p.wall};
  room[accent < 2 ? accent : accent + 2] = p.wall_accent;
  s.add_box({x0, -H, z0}, {x1, 0, z1}, room, true);

  // Furniture in a band up to 0.9 m from the walls; each wall gets a few pieces.
  const int kinds[] = {p.wood, p.cardboard, p.metal, p.wood, p.fabric, p.door};
  for (int side = 0; side < 4; ++side) {
    const double len = side < 2 ? D : W, start = side < 2 ? z0 : x0;
    double at = start + rng.uniform(0.2, 0.8);
    while (at < start + len - 1.0) {
      const double w = rng.uniform(0.5, 1.8);
      if (at + w > start + len - 0.2) break;
      const int kind = kinds[rng.below(6)];
      if (kind == p.door) {  // a door: thin, tall
        detail::against_wall(s, side, at, 0.9, 0.04, 2.05, x0, x1, z0, z1, p.door);
        at += 0.9 + rng.uniform(0.3, 1.0);
        continue;
      }
      const double d = rng.uniform(0.35, 0.85), h = rng.uniform(0.4, 2.0);
      detail::against_wall(s, side, at, w, d, h, x0, x1, z0, z1, kind);
      if (kind == p.cardboard && rng.uniform() < 0.6)  // a stacked box
        detail::against_wall(s, side, at + 0.1, w * 0.7, d * 0.8, rng.uniform(0.25, 0.5), x0, x1,
                             z0, z1, p.cardboard, h);
      at += w + rng.uniform(0.1, 1.2);
    }
  }
  // Hot objects: a radiator under a wall, a person standing near a wall, a desk with a computer.
  const int rs = static_cast<int>(rng.below(4));
  const double rlen = rs < 2 ? D : W, rstart = rs < 2 ? z0 : x0;
  detail::against_wall(s, rs, rstart + rng.uniform(0.5, rlen - 1.8), 1.2, 0.1, 0.6, x0, x1, z0, z1,
                       p.radiator, 0.15);
  {
    const double a = rng.uniform(0, 6.283185307179586);
    const double px = std::cos(a) * (W / 2 - 0.55), pz = std::sin(a) * (D / 2 - 0.55);
    s.add_cylinder(std::clamp(px, x0 + 0.5, x1 - 0.5), std::clamp(pz, z0 + 0.5, z1 - 0.5), 0.2,
                   rng.uniform(1.6, 1.85), p.person, p.person);
  }
  {
    const int ds = (rs + 1 + static_cast<int>(rng.below(3))) % 4;
    const double dlen = ds < 2 ? D : W, dstart = ds < 2 ? z0 : x0;
    const double at = dstart + rng.uniform(0.3, dlen - 1.8);
    detail::against_wall(s, ds, at, 1.4, 0.7, 0.75, x0, x1, z0, z1, p.wood);
    detail::against_wall(s, ds, at + 0.4, 0.5, 0.06, 0.35, x0, x1, z0, z1, p.screen, 0.85);
    detail::against_wall(s, ds, at + 1.0, 0.2, 0.45, 0.45, x0, x1, z0, z1, p.pc, 0.75);
  }
  // Ceiling lamps on a grid.
  const int nx = std::max(1, static_cast<int>(W / 3)), nz = std::max(1, static_cast<int>(D / 3));
  for (int i = 0; i < nx; ++i)
    for (int k = 0; k < nz; ++k) {
      const double lx = x0 + W * (i + 0.5) / nx, lz = z0 + D * (k + 0.5) / nz;
      s.add_box({lx - 0.3, -H, lz - 0.3}, {lx + 0.3, -H + 0.05, lz + 0.3}, p.lamp);
      s.lamps.push_back({{lx, -H + 0.15, lz}, {1.0, 0.95, 0.85}, 1.0, rng.uniform(0, 6.3)});
    }
  s.path.kind = Path::Kind::Loop;
  s.path.center = {0, 0, 0};
  s.path.rx = std::max(0.5, W / 2 - 1.7);
  s.path.rz = std::max(0.5, D / 2 - 1.7);
  s.path.height = rng.uniform(1.2, 1.6);
  s.path_length = 1e9;
  s.build_grid(1.5);
  return s;
}

// A corridor (2.2-3.2 m wide) long enough for `length` metres of travel plus 10 m of view, with
// doors, radiators, cabinets, bins and people along the walls and lamps along the ceiling.
inline Scene make_corridor(std::uint64_t seed, double length, bool lights_on = true) {
  Rng rng(seed);
  Scene s;
  s.kind = SceneKind::Corridor;
  s.ambient_c = rng.uniform(19, 23);
  const double W = rng.uniform(2.2, 3.2), H = rng.uniform(2.5, 3.0), L = length + 11;
  const double x0 = -W / 2, x1 = W / 2, z0 = -1.5, z1 = L;
  const detail::IndoorPalette p = detail::indoor_palette(s, rng, lights_on);
  s.add_box({x0, -H, z0}, {x1, 0, z1}, {p.wall, p.wall, p.ceiling, p.floor, p.wall, p.wall_accent},
            true);
  for (int side = 0; side < 2; ++side) {
    double at = z0 + rng.uniform(0.5, 2.0);
    while (at < z1 - 1.5) {
      const double u = rng.uniform();
      if (u < 0.35) {
        detail::against_wall(s, side, at, 0.95, 0.04, 2.05, x0, x1, z0, z1, p.door);
        at += 0.95;
      } else if (u < 0.5) {
        detail::against_wall(s, side, at, 1.0, 0.1, 0.6, x0, x1, z0, z1, p.radiator, 0.15);
        at += 1.0;
      } else if (u < 0.72) {
        const double w = rng.uniform(0.6, 1.6);
        detail::against_wall(s, side, at, w, rng.uniform(0.3, 0.45), rng.uniform(0.8, 2.0), x0, x1,
                             z0, z1, rng.uniform() < 0.5 ? p.metal : p.wood);
        at += w;
      } else if (u < 0.86) {
        const double r = rng.uniform(0.15, 0.25);
        s.add_cylinder(side ? x1 - r - 0.05 : x0 + r + 0.05, at + r, r, rng.uniform(0.5, 0.9),
                       p.metal, p.cardboard);
        at += 2 * r;
      } else if (u < 0.93) {
        s.add_cylinder(side ? x1 - 0.3 : x0 + 0.3, at + 0.2, 0.2, rng.uniform(1.6, 1.85), p.person,
                       p.person);
        at += 0.4;
      } else {
        const double w = rng.uniform(0.5, 1.0);
        detail::against_wall(s, side, at, w, rng.uniform(0.3, 0.45), rng.uniform(0.3, 0.7), x0, x1,
                             z0, z1, p.cardboard);
        at += w;
      }
      at += rng.uniform(0.4, 2.5);
    }
  }
  for (double lz = z0 + 1.5; lz < z1; lz += 3.0) {
    s.add_box({-0.25, -H, lz - 0.6}, {0.25, -H + 0.05, lz + 0.6}, p.lamp);
    s.lamps.push_back({{0, -H + 0.15, lz}, {1.0, 0.96, 0.9}, 0.8, rng.uniform(0, 6.3)});
  }
  s.path.kind = Path::Kind::Line;
  s.path.x = 0;
  s.path.z0 = 0;
  s.path.lateral = std::min(0.2, W / 2 - 0.85);
  s.path.height = rng.uniform(1.2, 1.6);
  s.path_length = length;
  s.build_grid(1.0);
  return s;
}

// A street for `length` metres of travel plus 100 m of view: a road between sidewalks and
// building facades (6-24 m high, some alleys), poles with street lights, parked cars (some with a
// hot engine), pedestrians and bins; closed by a building across the far end.
inline Scene make_street(std::uint64_t seed, double length, bool night) {
  Rng rng(seed);
  Scene s;
  s.kind = SceneKind::Street;
  s.outdoor = true;
  s.ambient_c = night ? rng.uniform(4, 10) : rng.uniform(12, 18);
  s.sky_c = night ? -30 : -20;
  s.sun_heating = night ? 0 : 2.5;
  const double a = rng.uniform(-0.9, 0.9);
  s.sun_dir = Vec3(std::sin(a) * 0.6, -0.7, std::cos(a) * 0.6).normalized();
  const double road = rng.uniform(3.5, 5.0), walk = rng.uniform(2.5, 3.5), front = road + walk;
  const double zs = -25, ze = length + 100;

  Material m;
  m.pattern = Pattern::Asphalt;
  m.color_a = detail::rgb(0.10, 0.10, 0.11);
  m.color_b = detail::rgb(0.85, 0.85, 0.80);
  m.scale = road;  // the pattern draws lane lines relative to this half width
  m.temp_offset = night ? 2.5 : 4.5;
  m.temp_amp = 2.0;
  m.wavelength = 4;
  const int asphalt = s.add(m);
  m = Material{};
  m.pattern = Pattern::Paving;
  m.color_a = detail::jitter(rng, detail::rgb(0.45, 0.43, 0.40), 0.15);
  m.color_b = m.color_a * 0.7;
  m.scale = 2.5;
  m.temp_offset = night ? 1.5 : 3.0;
  m.temp_amp = 1.5;
  const int paving = s.add(m);
  s.add_box({-road, 0, zs}, {road, 1, ze}, asphalt);
  s.add_box({-front - 20, -0.12, zs}, {-road, 1, ze}, paving);
  s.add_box({road, -0.12, zs}, {front + 20, 1, ze}, paving);

  // Facades: each building its own material.
  const auto facade = [&](bool sunny) {
    Material f;
    f.pattern = Pattern::Facade;
    f.color_a = detail::jitter(
        rng,
        detail::pick(rng, {detail::rgb(0.60, 0.55, 0.48), detail::rgb(0.45, 0.25, 0.18),
                           detail::rgb(0.70, 0.68, 0.62), detail::rgb(0.35, 0.38, 0.42)}),
        0.15);
    f.color_b = detail::rgb(0.08, 0.10, 0.13);  // glass
    f.scale = rng.uniform(2.6, 3.6);            // floor height, m
    f.temp_offset =
        (night ? 1.5 : 0.5) + (sunny && !night ? rng.uniform(0.5, 2.5) : rng.uniform(-1, 1));
    f.temp_amp = rng.uniform(1.0, 2.5);
    f.wavelength = 5;
    f.emission = night ? 0.6 : 0;  // lit windows
    return s.add(f);
  };
  for (int side = 0; side < 2; ++side) {
    const double sx = side ? 1 : -1;
    double z = zs;
    while (z < ze) {
      const double len = rng.uniform(8, 25), set = rng.uniform(0, 1.2), h = rng.uniform(6, 24);
      const int mat = facade((side == 0) == (s.sun_dir.x() > 0));  // the sun on its front?
      const double xin = sx * (front + set), xout = sx * (front + set + 14);
      s.add_box({std::min(xin, xout), -h, z}, {std::max(xin, xout), 0.5, z + len}, mat);
      z += len;
      if (rng.uniform() < 0.2) {  // an alley, closed by a building further back
        const double gap = rng.uniform(2, 5);
        const double bx = sx * (front + 18), bx2 = sx * (front + 30);
        s.add_box({std::min(bx, bx2), -rng.uniform(8, 20), z}, {std::max(bx, bx2), 0.5, z + gap},
                  facade(true));
        z += gap;
      }
    }
  }
  s.add_box({-front - 40, -30, ze}, {front + 40, 0.5, ze + 15}, facade(true));
  s.add_box({-front - 40, -30, zs - 15}, {front + 40, 0.5, zs}, facade(true));

  m = Material{};
  m.pattern = Pattern::Metal;
  m.color_a = detail::rgb(0.35, 0.37, 0.38);
  m.color_b = detail::rgb(0.22, 0.23, 0.24);
  m.scale = 8;
  m.temp_offset = night ? -1.0 : 1.0;
  const int pole = s.add(m);
  m = Material{};
  m.pattern = Pattern::Lamp;
  m.color_a = detail::rgb(0.9, 0.85, 0.7);
  m.color_b = detail::rgb(0.5, 0.5, 0.5);
  m.scale = 10;
  m.emission = night ? 3.0 : 0.0;
  m.temp_offset = night ? 12.0 : 3.0;
  const int lamp_head = s.add(m);
  for (int side = 0; side < 2; ++side) {
    const double sx = side ? 1 : -1, px = sx * (road + 0.45);
    for (double z = zs + rng.uniform(0, 10); z < ze - 5; z += rng.uniform(14, 22)) {
      const double h = rng.uniform(5.5, 7);
      s.add_cylinder(px, z, rng.uniform(0.08, 0.12), h, pole, pole, -0.12);
      const double ax = px - sx * 1.6;
      s.add_box({std::min(px, ax), -h - 0.12, z - 0.06}, {std::max(px, ax), -h + 0.0, z + 0.06},
                pole);
      s.add_box({ax - 0.25, -h, z - 0.18}, {ax + 0.25, -h + 0.12, z + 0.18}, lamp_head);
      if (night) s.lamps.push_back({{ax, -h + 0.3, z}, {1.0, 0.8, 0.5}, 3.0, 0});
    }
  }
  // Parked cars along both kerbs: a body and a cabin, some with a hot engine end.
  for (int side = 0; side < 2; ++side) {
    const double sx = side ? 1 : -1, cx = sx * (road - 1.15);
    for (double z = zs + rng.uniform(0, 8); z < ze - 8; z += rng.uniform(5.5, 14)) {
      if (rng.uniform() < 0.3) continue;
      Material c;
      c.pattern = Pattern::CarPaint;
      c.color_a = detail::jitter(
          rng,
          detail::pick(rng, {detail::rgb(0.6, 0.05, 0.04), detail::rgb(0.05, 0.12, 0.4),
                             detail::rgb(0.7, 0.7, 0.72), detail::rgb(0.04, 0.04, 0.05),
                             detail::rgb(0.25, 0.3, 0.25), detail::rgb(0.8, 0.65, 0.1)}),
          0.1);
      c.color_b = detail::rgb(0.06, 0.07, 0.08);
      c.scale = 4;
      c.temp_offset = night ? -1.0 : 2.0;
      c.temp_amp = 1.0;
      const double len = rng.uniform(3.8, 4.8), wid = rng.uniform(1.7, 1.9);
      if (rng.uniform() < 0.35) {  // recently driven
        const bool fwd = rng.uniform() < 0.5;
        c.hot_c = rng.uniform(38, 45);
        c.hot_axis = 2;
        c.hot_from = fwd ? z + len - 1.6 : z + 1.6;
        c.hot_to = fwd ? z + len - 0.5 : z + 0.5;
      }
      const int body = s.add(c);
      c.pattern = Pattern::Glass;
      c.hot_c = 0;
      const int cabin = s.add(c);
      c.pattern = Pattern::Metal;
      c.color_a = detail::rgb(0.04, 0.04, 0.04);
      c.color_b = detail::rgb(0.1, 0.1, 0.1);
      c.scale = 20;
      const int tyre = s.add(c);
      for (double wz : {z + 0.45, z + len - 1.15})
        s.add_box({cx - wid / 2 + 0.05, -0.6, wz}, {cx + wid / 2 - 0.05, 0, wz + 0.7}, tyre);
      s.add_box({cx - wid / 2, -1.0, z}, {cx + wid / 2, -0.18, z + len}, body);
      s.add_box({cx - wid / 2 + 0.1, -1.45, z + len * 0.25},
                {cx + wid / 2 - 0.1, -1.0, z + len * 0.75},
                {cabin, cabin, body, cabin, cabin, cabin});
    }
  }
  // People and bins on the sidewalks.
  m = Material{};
  m.pattern = Pattern::Fabric;
  m.scale = 40;
  for (int side = 0; side < 2; ++side) {
    const double sx = side ? 1 : -1;
    for (double z = zs + rng.uniform(0, 20); z < ze - 5; z += rng.uniform(10, 30)) {
      m.color_a = detail::jitter(
          rng,
          detail::pick(rng, {detail::rgb(0.15, 0.2, 0.35), detail::rgb(0.5, 0.1, 0.1),
                             detail::rgb(0.3, 0.3, 0.3)}),
          0.2);
      m.color_b = m.color_a * 0.5;
      const bool person = rng.uniform() < 0.6;
      m.hot_c = person ? rng.uniform(35, 37) : 0;
      m.pattern = person ? Pattern::Fabric : Pattern::Metal;
      m.temp_offset = person ? 0 : 1;
      const int mat = s.add(m);
      const double x = sx * (road + rng.uniform(0.9, walk - 0.5));
      s.add_cylinder(x, z, person ? 0.22 : 0.3, person ? rng.uniform(1.6, 1.85) : 0.9, mat, mat,
                     -0.12);
    }
  }
  s.path.kind = Path::Kind::Line;
  // In the lane between the parked cars (which reach road - 2.1 from the middle).
  s.path.x = -0.3 * (road - 2.1);
  s.path.z0 = 0;
  s.path.lateral = 0.3;
  s.path.height = rng.uniform(1.4, 1.7);
  s.path_length = length;
  s.build_grid(4.0, 60.0);
  return s;
}

}  // namespace tsfm::synth
