// The half-cheetah model: our MJCF (authored from spec §8.4), compiled once, and the fixed facts
// of its 6x1 agent split (spec §8.2). MuJoCo's error and warning handlers are installed here.
#pragma once

#include <mujoco/mujoco.h>

#include <array>
#include <memory>
#include <string>
#include <string_view>

namespace matgat::cheetah {

inline constexpr int kAgents = 6;      // A: one per joint, 6x1
inline constexpr int kNq = 9;          // rootx, rootz, rooty, bthigh, bshin, bfoot, fthigh, fshin, ffoot
inline constexpr int kFrameSkip = 5;   // mj_step calls per env step (gym half_cheetah.py)
inline constexpr double kTimestep = 0.01;
inline constexpr double kDt = kFrameSkip * kTimestep;  // 0.05 s per env step
inline constexpr int kEpisodeLimit = 1000;             // HalfCheetah-v2 max_episode_steps
inline constexpr double kCtrlCostWeight = 0.1;         // gym half_cheetah_v3.py ctrl_cost_weight
inline constexpr double kResetNoise = 0.1;             // U(-0.1, 0.1) on qpos, 0.1 N(0,1) on qvel

// Actuators in XML order (spec §8.4): name and gear.
inline constexpr std::array<const char*, 6> kActuatorNames = {"bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"};
inline constexpr std::array<double, 6> kActuatorGears = {120, 90, 60, 120, 60, 30};
// The paper's labels for the joint-disable experiment, in actuator order (spec §9.1).
inline constexpr std::array<const char*, 6> kPaperJointNames = {"back_thigh", "back_shin", "back_foot",
                                                                "fore_thigh", "fore_shin", "fore_foot"};

// Agents in MAMUJOCO's 6x1 partition order (spec §8.2): joint name, its qpos/qvel index, and the
// actuator each action map drives.
inline constexpr std::array<const char*, 6> kAgentJoints = {"bfoot", "bshin", "bthigh", "ffoot", "fshin", "fthigh"};
inline constexpr std::array<int, 6> kAgentQpos = {5, 4, 3, 8, 7, 6};
inline constexpr std::array<int, 6> kAgentActuatorMamujoco = {2, 1, 0, 5, 4, 3};  // each agent its own joint
inline constexpr std::array<int, 6> kAgentActuatorMat = {0, 1, 2, 3, 4, 5};       // MAT: agent i -> actuator i

// Kinematic chain bfoot-bshin-bthigh-fthigh-fshin-ffoot as agent ids (spec §8.2, §10.2).
inline constexpr std::array<std::array<int, 2>, 5> kChainEdges = {{{0, 1}, {1, 2}, {2, 5}, {5, 4}, {4, 3}}};

// The embedded MJCF text, and the name it is loaded under.
std::string_view half_cheetah_mjcf();
inline constexpr const char* kModelName = "matgat_half_cheetah.xml";

struct ModelDeleter {
  void operator()(mjModel* m) const { mj_deleteModel(m); }
};
struct DataDeleter {
  void operator()(mjData* d) const { mj_deleteData(d); }
};
using ModelPtr = std::unique_ptr<mjModel, ModelDeleter>;
using DataPtr = std::unique_ptr<mjData, DataDeleter>;

// Routes mju_error to a thrown matgat::Error carrying MuJoCo's text, and mju_warning to a
// per-thread record (the env reads the d->warning counters itself). Idempotent.
void install_mujoco_handlers();

// The last MuJoCo warning text seen on this thread ("" if none).
const std::string& last_mujoco_warning();

// Compiles MJCF text through MuJoCo's virtual file system (no file on disk). A failure throws
// matgat::Error naming `name` and MuJoCo's own message.
ModelPtr load_model_from_mjcf(std::string_view mjcf, const std::string& name);

// The shared compiled half-cheetah (compiled once per process, then read-only).
const mjModel* half_cheetah_model();

// Checks the compiled model's layout against what the env assumes (nq, nv, nu, joint and
// actuator order); throws matgat::Error otherwise.
void check_model_layout(const mjModel* m);

}  // namespace matgat::cheetah
