// One map's terrain (spec §2 "Map geometry"): a 32 x 32 level grid decoded as the spec describes,
// walls where ground movement or sight is blocked, and three Embree scenes built from them,
// shared read-only by every env of the map.
//   ground: pathable-area edges and cliffs (blocks every ground unit but the colossus)
//   walker: pathable-area edges only (the colossus walks over cliffs)
//   sight:  vertical faces between levels, spanning [low, high]; a ray at the observer's height
//           + 0.5 is stopped by a face that rises above it, so low ground does not see high ground.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

struct RTCDeviceTy;
struct RTCSceneTy;

namespace matgat::combat {

struct MapDef;

// One batch of segment queries (up to 16, an Embree packet).
struct RayPacket {
  alignas(64) float x0[16], y0[16], z[16], dx[16], dy[16];
  int n = 0;
  alignas(64) int hit[16];  // result: 1 = blocked
};

enum SceneKind { kSceneGround = 0, kSceneWalker = 1, kSceneSight = 2 };

class Terrain {
 public:
  explicit Terrain(const MapDef& def);
  ~Terrain();
  Terrain(const Terrain&) = delete;
  Terrain& operator=(const Terrain&) = delete;

  static int cell(float x, float y) {  // index of the cell holding (x, y), clamped to the map
    int i = static_cast<int>(x), j = static_cast<int>(y);
    i = i < 0 ? 0 : i > 31 ? 31 : i;
    j = j < 0 ? 0 : j > 31 ? 31 : j;
    return j * 32 + i;
  }
  int level(int c) const { return level_[c]; }
  int max_level() const { return max_level_; }
  // SMAC can_move: the cell (int(x), int(y)) lies in the map and is pathable.
  bool pathable_at(float x, float y) const {
    if (!(x >= 0 && y >= 0 && x < 32 && y < 32)) return false;
    return pathable_[static_cast<int>(y) * 32 + static_cast<int>(x)] != 0;
  }
  // No wall of `scene` lies within this distance of any point of cell c (a ray shorter than it,
  // starting in c, cannot hit; lets the step skip most queries).
  float clearance(SceneKind scene, int c) const { return clearance_[scene][c]; }
  bool has_cliffs() const { return has_cliffs_; }

  // Is the segment (x0, y0, z) -> (x0 + dx, y0 + dy, z) blocked? One ray, asked as a packet of
  // one so that it gets the same answer as the same ray in a blocked16 packet.
  bool blocked(SceneKind scene, float x0, float y0, float z, float dx, float dy) const;
  // The same for a packet of p.n rays (rtcOccluded16).
  void blocked16(SceneKind scene, RayPacket& p) const;

  // Ground path toward a goal cell around cliffs: BFS steps from cell c to goal g (255 = none).
  int path_steps(int g, int c) const { return path_[static_cast<size_t>(g) * 1024 + c]; }
  // The 8-neighbour of c one BFS step closer to g (c itself if none).
  int path_next(int g, int c) const;

  int64_t wall_count(SceneKind s) const { return walls_[s]; }

 private:
  struct Wall {
    float x0, y0, x1, y1, zlo, zhi;
  };
  void build_levels(const MapDef& def);
  void build_walls();
  void build_scenes();
  void build_clearance();
  void build_paths();
  bool passable_step(int a, int b) const;  // ground unit (not colossus) from cell a to 8-neighbour b

  std::vector<int8_t> level_;     // (32*32)
  std::vector<uint8_t> pathable_; // (32*32)
  std::vector<uint8_t> ramp_x_;   // (32*32) edge between cell c and c+1 (east) is a ramp
  std::vector<uint8_t> ramp_y_;   // (32*32) edge between cell c and c+32 (north) is a ramp
  std::vector<Wall> wall_list_[3];
  std::vector<float> clearance_[3];  // (32*32)
  std::vector<uint8_t> path_;        // (1024*1024) BFS steps, only on maps with cliffs
  int max_level_ = 0;
  bool has_cliffs_ = false;
  int64_t walls_[3] = {0, 0, 0};
  RTCDeviceTy* device_ = nullptr;
  RTCSceneTy* scene_[3] = {nullptr, nullptr, nullptr};
};

}  // namespace matgat::combat
