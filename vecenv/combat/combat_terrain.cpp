#include "vecenv/combat/combat_terrain.h"

#include <embree3/rtcore.h>

#include <algorithm>
#include <cmath>
#include <deque>
#include <limits>

#include "core/error.h"
#include "vecenv/combat/combat_data.h"

namespace matgat::combat {
namespace {

constexpr int kN = kMapSize;
int idx(int i, int j) { return j * kN + i; }
bool inside(int i, int j) { return i >= 0 && j >= 0 && i < kN && j < kN; }

// Distance between the axis-aligned boxes [ax0, ax1] x [ay0, ay1] and [bx0, bx1] x [by0, by1].
float box_distance(float ax0, float ax1, float ay0, float ay1, float bx0, float bx1, float by0, float by1) {
  const float gx = std::max({0.0f, bx0 - ax1, ax0 - bx1}), gy = std::max({0.0f, by0 - ay1, ay0 - by1});
  return std::sqrt(gx * gx + gy * gy);
}

}  // namespace

Terrain::Terrain(const MapDef& def) {
  build_levels(def);
  build_walls();
  build_clearance();
  build_scenes();
  if (has_cliffs_) build_paths();
}

Terrain::~Terrain() {
  for (auto* s : scene_)
    if (s) rtcReleaseScene(s);
  if (device_) rtcReleaseDevice(device_);
}

// Levels decoded from t3SyncCliffLevel as spec §2 describes them (cell (i, j) covers
// [i, i+1) x [j, j+1)); the level-0 ground around the playable area is not pathable.
void Terrain::build_levels(const MapDef& def) {
  level_.assign(kN * kN, 0);
  ramp_x_.assign(kN * kN, 0);
  ramp_y_.assign(kN * kN, 0);
  for (int j = 0; j < kN; ++j)
    for (int i = 0; i < kN; ++i) {
      int8_t l = 0;
      if (def.terrain == 0) {
        l = (j >= 7 && j <= 24) ? 1 : 0;  // the band across the full width, y 7-24
      } else if (def.terrain == 1) {
        // 6h_vs_8z: the octagon x 7-22, y 7-20 with 3-cell corner cuts.
        const bool box = i >= 7 && i <= 22 && j >= 7 && j <= 20;
        const bool cut = (i - 7) + (j - 7) < 3 || (22 - i) + (j - 7) < 3 || (i - 7) + (20 - j) < 3 ||
                         (22 - i) + (20 - j) < 3;
        l = box && !cut ? 1 : 0;
      } else {
        // 2c_vs_64zg: level 1 at y 5-20, the level-2 plateau x 7-24, y 13-20.
        if (j >= 5 && j <= 20) l = 1;
        if (i >= 7 && i <= 24 && j >= 13 && j <= 20) l = 2;
      }
      level_[idx(i, j)] = l;
    }
  if (def.terrain == 2) {
    // Ramps (our choice, docs/combat.md): two cells wide at the plateau's west and east faces.
    for (int j : {15, 16}) {
      ramp_x_[idx(6, j)] = 1;
      ramp_x_[idx(24, j)] = 1;
    }
  }
  pathable_.assign(kN * kN, 0);
  for (int c = 0; c < kN * kN; ++c) {
    pathable_[c] = level_[c] >= 1;
    max_level_ = std::max<int>(max_level_, level_[c]);
  }
}

// Walls on the cell edges: between (i, j) and its east / north neighbour, outside cells unpathable.
void Terrain::build_walls() {
  auto lvl = [&](int i, int j) { return inside(i, j) ? level_[idx(i, j)] : -1; };
  auto pth = [&](int i, int j) { return inside(i, j) && pathable_[idx(i, j)]; };
  for (int j = -1; j < kN; ++j)
    for (int i = -1; i < kN; ++i)
      for (int dir = 0; dir < 2; ++dir) {
        const int ni = i + (dir == 0), nj = j + (dir == 1);
        if (!inside(i, j) && !inside(ni, nj)) continue;
        if (dir == 0 && (j < 0)) continue;
        if (dir == 1 && (i < 0)) continue;
        const bool ramp = inside(i, j) && (dir == 0 ? ramp_x_[idx(i, j)] : ramp_y_[idx(i, j)]);
        Wall w{};
        if (dir == 0) w = {static_cast<float>(ni), static_cast<float>(j), static_cast<float>(ni), static_cast<float>(j + 1), 0, 0};
        else w = {static_cast<float>(i), static_cast<float>(nj), static_cast<float>(i + 1), static_cast<float>(nj), 0, 0};
        const bool pa = pth(i, j), pb = pth(ni, nj);
        const int la = lvl(i, j), lb = lvl(ni, nj);
        if (pa != pb) {
          Wall m = w;
          m.zlo = -1;
          m.zhi = 8;
          wall_list_[kSceneGround].push_back(m);
          wall_list_[kSceneWalker].push_back(m);
        } else if (pa && la != lb && !ramp) {
          Wall m = w;
          m.zlo = -1;
          m.zhi = 8;
          wall_list_[kSceneGround].push_back(m);
          has_cliffs_ = true;
        }
        if (inside(i, j) && inside(ni, nj) && la != lb) {
          Wall s = w;
          s.zlo = static_cast<float>(std::min(la, lb));
          s.zhi = static_cast<float>(std::max(la, lb));
          wall_list_[kSceneSight].push_back(s);
        }
      }
  for (int s = 0; s < 3; ++s) walls_[s] = static_cast<int64_t>(wall_list_[s].size());
}

void Terrain::build_clearance() {
  for (int s = 0; s < 3; ++s) {
    clearance_[s].assign(kN * kN, std::numeric_limits<float>::infinity());
    for (int j = 0; j < kN; ++j)
      for (int i = 0; i < kN; ++i) {
        float best = std::numeric_limits<float>::infinity();
        for (const Wall& w : wall_list_[s])
          best = std::min(best, box_distance(static_cast<float>(i), static_cast<float>(i + 1), static_cast<float>(j),
                                             static_cast<float>(j + 1), std::min(w.x0, w.x1), std::max(w.x0, w.x1),
                                             std::min(w.y0, w.y1), std::max(w.y0, w.y1)));
        clearance_[s][idx(i, j)] = best;
      }
  }
}

void Terrain::build_scenes() {
  device_ = rtcNewDevice("threads=1,verbose=0");
  if (!device_) throw Error(cat("Embree: rtcNewDevice failed (error ", static_cast<int>(rtcGetDeviceError(nullptr)), ")"));
  for (int s = 0; s < 3; ++s) {
    scene_[s] = rtcNewScene(device_);
    rtcSetSceneBuildQuality(scene_[s], RTC_BUILD_QUALITY_HIGH);
    const auto& walls = wall_list_[s];
    if (!walls.empty()) {
      RTCGeometry g = rtcNewGeometry(device_, RTC_GEOMETRY_TYPE_QUAD);
      auto* v = static_cast<float*>(
          rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), walls.size() * 4));
      auto* q = static_cast<unsigned*>(
          rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT4, 4 * sizeof(unsigned), walls.size()));
      for (size_t k = 0; k < walls.size(); ++k) {
        const Wall& w = walls[k];
        const float pts[4][3] = {{w.x0, w.y0, w.zlo}, {w.x1, w.y1, w.zlo}, {w.x1, w.y1, w.zhi}, {w.x0, w.y0, w.zhi}};
        for (int p = 0; p < 4; ++p)
          for (int a = 0; a < 3; ++a) v[(k * 4 + p) * 3 + a] = pts[p][a];
        for (int p = 0; p < 4; ++p) q[k * 4 + p] = static_cast<unsigned>(k * 4 + p);
      }
      rtcCommitGeometry(g);
      rtcAttachGeometry(scene_[s], g);
      rtcReleaseGeometry(g);
    }
    rtcCommitScene(scene_[s]);
  }
  const RTCError err = rtcGetDeviceError(device_);
  if (err != RTC_ERROR_NONE) throw Error(cat("Embree: building the terrain scenes failed (error ", static_cast<int>(err), ")"));
}

bool Terrain::blocked(SceneKind scene, float x0, float y0, float z, float dx, float dy) const {
  // A packet of one: Embree's single-ray and packet kernels may decide a grazing ray differently
  // (seen on AVX2 Embree at map edges), and the simulator asks every query through the packets.
  RayPacket p;
  p.x0[0] = x0;
  p.y0[0] = y0;
  p.z[0] = z;
  p.dx[0] = dx;
  p.dy[0] = dy;
  p.n = 1;
  blocked16(scene, p);
  return p.hit[0] != 0;
}

void Terrain::blocked16(SceneKind scene, RayPacket& p) const {
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  alignas(64) int valid[16];
  RTCRay16 r;
  for (int k = 0; k < 16; ++k) {
    const bool on = k < p.n;
    valid[k] = on ? -1 : 0;
    r.org_x[k] = on ? p.x0[k] : 0;
    r.org_y[k] = on ? p.y0[k] : 0;
    r.org_z[k] = on ? p.z[k] : 0;
    r.dir_x[k] = on ? p.dx[k] : 1;
    r.dir_y[k] = on ? p.dy[k] : 0;
    r.dir_z[k] = 0;
    r.tnear[k] = 0;
    r.tfar[k] = 1;
    r.mask[k] = 0xFFFFFFFFu;
    r.time[k] = 0;
    r.flags[k] = 0;
    r.id[k] = 0;
  }
  rtcOccluded16(valid, scene_[scene], &ctx, &r);
  for (int k = 0; k < p.n; ++k) p.hit[k] = r.tfar[k] < 0;
}

bool Terrain::passable_step(int a, int b) const {
  const int ai = a % kN, aj = a / kN, bi = b % kN, bj = b / kN;
  if (!pathable_[b]) return false;
  auto ortho = [&](int c0, int c1) {
    if (!pathable_[c0] || !pathable_[c1]) return false;
    if (level_[c0] == level_[c1]) return true;
    const int lo = std::min(c0, c1);
    return (c1 - c0 == 1 || c0 - c1 == 1) ? ramp_x_[lo] != 0 : ramp_y_[lo] != 0;
  };
  if (ai == bi || aj == bj) return ortho(a, b);
  return ortho(a, idx(bi, aj)) && ortho(idx(bi, aj), b) && ortho(a, idx(ai, bj)) && ortho(idx(ai, bj), b);
}

namespace {
constexpr int kNbr[8][2] = {{1, 0}, {0, 1}, {-1, 0}, {0, -1}, {1, 1}, {-1, 1}, {-1, -1}, {1, -1}};
}

void Terrain::build_paths() {
  path_.assign(static_cast<size_t>(kN * kN) * kN * kN, 255);
  std::vector<int> queue(kN * kN);
  for (int g = 0; g < kN * kN; ++g) {
    if (!pathable_[g]) continue;
    uint8_t* d = &path_[static_cast<size_t>(g) * kN * kN];
    int head = 0, tail = 0;
    d[g] = 0;
    queue[tail++] = g;
    while (head < tail) {
      const int c = queue[head++];
      const int ci = c % kN, cj = c / kN;
      for (const auto& o : kNbr) {
        const int ni = ci + o[0], nj = cj + o[1];
        if (!inside(ni, nj)) continue;
        const int n = idx(ni, nj);
        if (d[n] != 255 || !passable_step(n, c)) continue;
        d[n] = static_cast<uint8_t>(std::min(254, d[c] + 1));
        queue[tail++] = n;
      }
    }
  }
}

int Terrain::path_next(int g, int c) const {
  const int ci = c % kN, cj = c / kN;
  int best = c, best_d = path_steps(g, c);
  for (const auto& o : kNbr) {
    const int ni = ci + o[0], nj = cj + o[1];
    if (!inside(ni, nj)) continue;
    const int n = idx(ni, nj);
    const int dn = path_steps(g, n);
    if (dn < best_d && passable_step(c, n)) {
      best = n;
      best_d = dn;
    }
  }
  return best;
}

}  // namespace matgat::combat
