// The compiled half-cheetah against spec §8.4 (masses and inertias derived there with MuJoCo 2.2.2).
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <string>

#include "core/error.h"
#include "vecenv/cheetah/cheetah_model.h"

namespace matgat::cheetah {
namespace {

struct BodyFact {
  const char* name;
  double mass;
  double inertia[3];
  double com[3];  // CoM in the body frame (body_ipos)
};

// spec §8.4 table: mass kg, body inertia diag, CoM (torso: the spec's CoM; others: geom pos)
const BodyFact kBodies[] = {
    {"torso", 6.2502, {0.8971, 0.8857, 0.01796}, {0.1524, 0, 0.0254}},
    {"bthigh", 1.5435, {0.01684, 0.01684, 0.001576}, {0.1, 0, -0.13}},
    {"bshin", 1.5874, {0.01827, 0.01827, 0.001623}, {-0.14, 0, -0.07}},
    {"bfoot", 1.0954, {0.006352, 0.006352, 0.001102}, {0.03, 0, -0.097}},
    {"fthigh", 1.4381, {0.01374, 0.01374, 0.001464}, {-0.07, 0, -0.12}},
    {"fshin", 1.2008, {0.008222, 0.008222, 0.001213}, {0.065, 0, -0.09}},
    {"ffoot", 0.8845, {0.003529, 0.003529, 0.000879}, {0.045, 0, -0.07}},
};

struct JointFact {
  const char* name;
  double lo, hi, stiffness, damping;
};
const JointFact kJoints[] = {
    {"bthigh", -0.52, 1.05, 240, 6},   {"bshin", -0.785, 0.785, 180, 4.5}, {"bfoot", -0.4, 0.785, 120, 3},
    {"fthigh", -1, 0.7, 180, 4.5},     {"fshin", -1.2, 0.87, 120, 3},      {"ffoot", -0.5, 0.5, 60, 1.5},
};

int body_id(const mjModel* m, const char* name) {
  const int id = mj_name2id(m, mjOBJ_BODY, name);
  EXPECT_GE(id, 0) << name;
  return id;
}

TEST(CheetahModel, DimensionsAndOptions) {
  const mjModel* m = half_cheetah_model();
  EXPECT_EQ(m->nq, 9);
  EXPECT_EQ(m->nv, 9);
  EXPECT_EQ(m->nu, 6);
  EXPECT_EQ(m->nbody, 8);  // world + 7
  EXPECT_EQ(m->njnt, 9);
  EXPECT_EQ(m->opt.timestep, 0.01);
  EXPECT_EQ(m->opt.gravity[2], -9.81);
  EXPECT_EQ(m->opt.integrator, mjINT_EULER);
  EXPECT_EQ(m->opt.solver, mjSOL_NEWTON);
  EXPECT_EQ(m->opt.iterations, 100);
  EXPECT_EQ(m->opt.tolerance, 1e-8);
  EXPECT_EQ(m->opt.cone, mjCONE_PYRAMIDAL);
  EXPECT_EQ(m->nstack, 30000);  // deviations from gym's sizes: capacities only (cheetah_model.cpp)
  EXPECT_EQ(m->njmax, 150);
}

TEST(CheetahModel, TotalMassIs14) {
  const mjModel* m = half_cheetah_model();
  double total = 0;
  for (int b = 0; b < m->nbody; ++b) total += m->body_mass[b];
  EXPECT_NEAR(total, 14.000, 1e-9);
}

TEST(CheetahModel, BodyMassesInertiasAndComMatchSpec) {
  const mjModel* m = half_cheetah_model();
  for (const auto& f : kBodies) {
    const int b = body_id(m, f.name);
    EXPECT_NEAR(m->body_mass[b], f.mass, 1e-3) << f.name;
    for (int k = 0; k < 3; ++k) {
      // the table has 4 significant digits: within 1e-3 relative
      EXPECT_NEAR(m->body_inertia[3 * b + k], f.inertia[k], 1e-3 * f.inertia[k]) << f.name << " inertia " << k;
      EXPECT_NEAR(m->body_ipos[3 * b + k], f.com[k], 1e-3) << f.name << " com " << k;
    }
  }
}

TEST(CheetahModel, JointsMatchSpec) {
  const mjModel* m = half_cheetah_model();
  const char* roots[] = {"rootx", "rootz", "rooty"};
  for (int i = 0; i < 3; ++i) {
    const int j = mj_name2id(m, mjOBJ_JOINT, roots[i]);
    ASSERT_EQ(j, i);
    EXPECT_EQ(m->jnt_limited[j], 0);
    EXPECT_EQ(m->jnt_stiffness[j], 0);
    EXPECT_EQ(m->dof_damping[m->jnt_dofadr[j]], 0);
    EXPECT_EQ(m->dof_armature[m->jnt_dofadr[j]], 0);
  }
  EXPECT_EQ(m->jnt_type[0], mjJNT_SLIDE);
  EXPECT_EQ(m->jnt_type[1], mjJNT_SLIDE);
  EXPECT_EQ(m->jnt_type[2], mjJNT_HINGE);
  for (int i = 0; i < 6; ++i) {
    const JointFact& f = kJoints[i];
    const int j = mj_name2id(m, mjOBJ_JOINT, f.name);
    ASSERT_EQ(j, 3 + i) << f.name;
    EXPECT_EQ(m->jnt_qposadr[j], 3 + i);
    EXPECT_EQ(m->jnt_type[j], mjJNT_HINGE);
    EXPECT_EQ(m->jnt_limited[j], 1);
    EXPECT_DOUBLE_EQ(m->jnt_range[2 * j], f.lo);
    EXPECT_DOUBLE_EQ(m->jnt_range[2 * j + 1], f.hi);
    EXPECT_DOUBLE_EQ(m->jnt_stiffness[j], f.stiffness);
    EXPECT_DOUBLE_EQ(m->dof_damping[m->jnt_dofadr[j]], f.damping);
    EXPECT_DOUBLE_EQ(m->dof_armature[m->jnt_dofadr[j]], 0.1);
    EXPECT_DOUBLE_EQ(m->jnt_solimp[mjNIMP * j + 1], 0.8);
    EXPECT_DOUBLE_EQ(m->jnt_solref[mjNREF * j], 0.02);
    EXPECT_EQ(m->jnt_axis[3 * j + 1], 1.0);  // hinge about y
  }
  for (int i = 0; i < m->nq; ++i) EXPECT_EQ(m->qpos_spring[i], 0.0) << i;  // spring reference qpos0 = 0
}

TEST(CheetahModel, ActuatorsHaveSpecGears) {
  const mjModel* m = half_cheetah_model();
  for (int a = 0; a < 6; ++a) {
    EXPECT_STREQ(mj_id2name(m, mjOBJ_ACTUATOR, a), kActuatorNames[a]);
    EXPECT_EQ(m->actuator_gear[6 * a], kActuatorGears[a]);
    EXPECT_EQ(m->actuator_ctrllimited[a], 1);
    EXPECT_EQ(m->actuator_ctrlrange[2 * a], -1.0);
    EXPECT_EQ(m->actuator_ctrlrange[2 * a + 1], 1.0);
    EXPECT_EQ(m->actuator_trnid[2 * a], 3 + a);
  }
}

TEST(CheetahModel, GeomsAreCapsulesThatOnlyTouchTheFloor) {
  const mjModel* m = half_cheetah_model();
  ASSERT_EQ(m->ngeom, 9);  // floor + torso + head + 6 limbs
  EXPECT_EQ(m->geom_type[0], mjGEOM_PLANE);
  EXPECT_EQ(m->geom_conaffinity[0], 1);
  for (int g = 1; g < m->ngeom; ++g) {
    EXPECT_EQ(m->geom_type[g], mjGEOM_CAPSULE) << g;
    EXPECT_DOUBLE_EQ(m->geom_size[3 * g], 0.046) << g;
    EXPECT_EQ(m->geom_contype[g], 1);
    EXPECT_EQ(m->geom_conaffinity[g], 0);
    EXPECT_EQ(m->geom_condim[g], 3);
    EXPECT_DOUBLE_EQ(m->geom_friction[3 * g], 0.4);
    EXPECT_DOUBLE_EQ(m->geom_friction[3 * g + 1], 0.1);
    EXPECT_DOUBLE_EQ(m->geom_solimp[mjNIMP * g + 1], 0.8);
  }
}

TEST(CheetahModel, SmallerCapacitiesGiveBitIdenticalPhysics) {
  // gym's <size> (njmax default 500, nstack 300000) vs ours, 3000 steps of changing controls
  std::string gym(half_cheetah_mjcf());
  const std::string ours = "<size njmax=\"150\" nstack=\"30000\"/>";
  const size_t at = gym.find(ours);
  ASSERT_NE(at, std::string::npos);
  gym.replace(at, ours.size(), "<size nstack=\"300000\"/>");
  ModelPtr mg = load_model_from_mjcf(gym, "gym_sizes.xml");
  const mjModel* m = half_cheetah_model();
  ASSERT_EQ(mg->njmax, 500);
  DataPtr a(mj_makeData(m)), b(mj_makeData(mg.get()));
  for (int t = 0; t < 3000; ++t) {
    for (int u = 0; u < 6; ++u) a->ctrl[u] = b->ctrl[u] = std::sin(0.01 * t * (u + 1) + u);
    mj_step(m, a.get());
    mj_step(mg.get(), b.get());
    ASSERT_EQ(std::memcmp(a->qpos, b->qpos, 9 * sizeof(double)), 0) << t;
    ASSERT_EQ(std::memcmp(a->qvel, b->qvel, 9 * sizeof(double)), 0) << t;
  }
  EXPECT_GT(a->ncon, 0);  // the run touched the floor
}

TEST(CheetahModel, BrokenMjcfNamesFileAndMuJoCoText) {
  try {
    load_model_from_mjcf("<mujoco><worldbody><bogus/></worldbody></mujoco>", "broken.xml");
    FAIL() << "expected an error";
  } catch (const Error& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("broken.xml"), std::string::npos) << msg;
    EXPECT_NE(msg.find("bogus"), std::string::npos) << msg;  // MuJoCo's own schema message
  }
}

TEST(CheetahModel, MujocoErrorBecomesMatgatError) {
  install_mujoco_handlers();
  try {
    mju_error("test error from mju_error");
    FAIL() << "mju_error returned";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("test error from mju_error"), std::string::npos);
  }
  mju_warning("test warning");
  EXPECT_EQ(last_mujoco_warning(), "test warning");
}

}  // namespace
}  // namespace matgat::cheetah
