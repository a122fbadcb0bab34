#include "vecenv/cheetah/cheetah_model.h"

#include <cstring>
#include <mutex>

#include "core/error.h"

namespace matgat::cheetah {
namespace {

// Half-cheetah MJCF written from the facts of spec §8.4 (which were read from openai/gym
// gym/envs/mujoco/assets/half_cheetah.xml @ bc21295): capsules of radius 0.046, per-joint
// range/stiffness/damping, motor gears 120/90/60/120/60/30, timestep 0.01, total mass 14.
// Visual-only elements (materials, textures, cameras, lights) are left out: they do not
// change the physics. Deviation in <size>: njmax 150 (gym: default 500) and nstack 30000
// (gym: 300000). Both are capacities, not physics (a test steps both bit for bit alike); gym's
// make every mjData 3.2 MB (efc_AR alone is njmax^2 doubles), all of it memset by mj_makeData
// (12 ms each); ours take 0.45 MB. The model never needs more than 16 contacts x 4 pyramid rows
// + 6 limits = 70 constraint rows and peaks below 1000 stack mjtNums (the soak test checks the
// margins; overflowing either is a MuJoCo warning, which ends the episode as sim_unstable).
constexpr const char* kMjcf = R"MJCF(<mujoco model="matgat_half_cheetah">
  <compiler angle="radian" coordinate="local" inertiafromgeom="true" settotalmass="14"/>
  <option gravity="0 0 -9.81" timestep="0.01"/>
  <size njmax="150" nstack="30000"/>
  <default>
    <joint armature="0.1" damping="0.01" stiffness="8" limited="true"
           solimplimit="0 0.8 0.03" solreflimit="0.02 1"/>
    <geom contype="1" conaffinity="0" condim="3" friction="0.4 0.1 0.1"
          solimp="0.0 0.8 0.01" solref="0.02 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" pos="0 0 0" size="40 40 40" contype="1" conaffinity="1" condim="3"/>
    <body name="torso" pos="0 0 0.7">
      <joint name="rootx" type="slide" axis="1 0 0" pos="0 0 0" limited="false" stiffness="0" damping="0" armature="0"/>
      <joint name="rootz" type="slide" axis="0 0 1" pos="0 0 0" limited="false" stiffness="0" damping="0" armature="0"/>
      <joint name="rooty" type="hinge" axis="0 1 0" pos="0 0 0" limited="false" stiffness="0" damping="0" armature="0"/>
      <geom name="torso" type="capsule" fromto="-0.5 0 0 0.5 0 0" size="0.046"/>
      <geom name="head" type="capsule" pos="0.6 0 0.1" axisangle="0 1 0 0.87" size="0.046 0.15"/>
      <body name="bthigh" pos="-0.5 0 0">
        <joint name="bthigh" type="hinge" axis="0 1 0" pos="0 0 0" range="-0.52 1.05" stiffness="240" damping="6"/>
        <geom name="bthigh" type="capsule" pos="0.1 0 -0.13" axisangle="0 1 0 -3.8" size="0.046 0.145"/>
        <body name="bshin" pos="0.16 0 -0.25">
          <joint name="bshin" type="hinge" axis="0 1 0" pos="0 0 0" range="-0.785 0.785" stiffness="180" damping="4.5"/>
          <geom name="bshin" type="capsule" pos="-0.14 0 -0.07" axisangle="0 1 0 -2.03" size="0.046 0.15"/>
          <body name="bfoot" pos="-0.28 0 -0.14">
            <joint name="bfoot" type="hinge" axis="0 1 0" pos="0 0 0" range="-0.4 0.785" stiffness="120" damping="3"/>
            <geom name="bfoot" type="capsule" pos="0.03 0 -0.097" axisangle="0 1 0 -0.27" size="0.046 0.094"/>
          </body>
        </body>
      </body>
      <body name="fthigh" pos="0.5 0 0">
        <joint name="fthigh" type="hinge" axis="0 1 0" pos="0 0 0" range="-1 0.7" stiffness="180" damping="4.5"/>
        <geom name="fthigh" type="capsule" pos="-0.07 0 -0.12" axisangle="0 1 0 0.52" size="0.046 0.133"/>
        <body name="fshin" pos="-0.14 0 -0.24">
          <joint name="fshin" type="hinge" axis="0 1 0" pos="0 0 0" range="-1.2 0.87" stiffness="120" damping="3"/>
          <geom name="fshin" type="capsule" pos="0.065 0 -0.09" axisangle="0 1 0 -0.6" size="0.046 0.106"/>
          <body name="ffoot" pos="0.13 0 -0.18">
            <joint name="ffoot" type="hinge" axis="0 1 0" pos="0 0 0" range="-0.5 0.5" stiffness="60" damping="1.5"/>
            <geom name="ffoot" type="capsule" pos="0.045 0 -0.07" axisangle="0 1 0 -0.6" size="0.046 0.07"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="bthigh" joint="bthigh" gear="120"/>
    <motor name="bshin" joint="bshin" gear="90"/>
    <motor name="bfoot" joint="bfoot" gear="60"/>
    <motor name="fthigh" joint="fthigh" gear="120"/>
    <motor name="fshin" joint="fshin" gear="60"/>
    <motor name="ffoot" joint="ffoot" gear="30"/>
  </actuator>
</mujoco>
)MJCF";

thread_local std::string t_last_warning;

// mju_error must not return (MuJoCo 2.2 would carry on with broken state); a C++ exception
// unwinds through MuJoCo's C frames (x86-64 always has unwind tables).
void on_mujoco_error(const char* msg) { throw Error(cat("MuJoCo error: ", msg)); }

void on_mujoco_warning(const char* msg) { t_last_warning.assign(msg); }

// Frees a VFS on scope exit.
struct VfsGuard {
  mjVFS* vfs;
  ~VfsGuard() { mj_deleteVFS(vfs); }
};

}  // namespace

std::string_view half_cheetah_mjcf() { return kMjcf; }

void install_mujoco_handlers() {
  static std::once_flag once;
  std::call_once(once, [] {
    mju_user_error = on_mujoco_error;
    mju_user_warning = on_mujoco_warning;
  });
}

const std::string& last_mujoco_warning() { return t_last_warning; }

ModelPtr load_model_from_mjcf(std::string_view mjcf, const std::string& name) {
  install_mujoco_handlers();
  if (name.empty() || name.size() >= mjMAXVFSNAME || name.find('/') != std::string::npos)
    throw Error(cat("MJCF name '", name, "': expected a plain file name shorter than ", mjMAXVFSNAME, " characters"));
  auto vfs = std::make_unique<mjVFS>();  // ~2 MB of name slots: keep it off the stack
  mj_defaultVFS(vfs.get());
  VfsGuard guard{vfs.get()};
  if (mj_makeEmptyFileVFS(vfs.get(), name.c_str(), static_cast<int>(mjcf.size())) != 0)
    throw Error(cat("MJCF '", name, "': MuJoCo's virtual file system refused the file"));
  const int idx = mj_findFileVFS(vfs.get(), name.c_str());
  std::memcpy(vfs->filedata[idx], mjcf.data(), mjcf.size());
  // mj_loadXML is not thread-safe in 2.2 (it keeps the last parsed XML in a global).
  static std::mutex load_mutex;
  std::lock_guard<std::mutex> lock(load_mutex);
  char err[1024] = "";
  mjModel* m = mj_loadXML(name.c_str(), vfs.get(), err, sizeof(err));
  if (!m) throw Error(cat("MJCF '", name, "' failed to load: ", err[0] ? err : "MuJoCo gave no message"));
  return ModelPtr(m);
}

void check_model_layout(const mjModel* m) {
  if (m->nq != kNq || m->nv != kNq || m->nu != kAgents)
    throw Error(cat("half-cheetah model: got nq=", m->nq, " nv=", m->nv, " nu=", m->nu, ", expected nq=nv=9, nu=6"));
  for (int a = 0; a < kAgents; ++a) {
    const int jnt = m->actuator_trnid[2 * a];
    const char* jname = mj_id2name(m, mjOBJ_JOINT, jnt);
    if (!jname || std::strcmp(jname, kActuatorNames[a]) != 0 || m->jnt_qposadr[jnt] != 3 + a)
      throw Error(cat("half-cheetah model: actuator ", a, " drives joint '", jname ? jname : "?",
                      "', expected '", kActuatorNames[a], "' at qpos ", 3 + a));
  }
}

const mjModel* half_cheetah_model() {
  static const ModelPtr model = [] {
    ModelPtr m = load_model_from_mjcf(half_cheetah_mjcf(), kModelName);
    check_model_layout(m.get());
    return m;
  }();
  return model.get();
}

}  // namespace matgat::cheetah
