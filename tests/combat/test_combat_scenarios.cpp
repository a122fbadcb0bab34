// Scripted scenarios with known outcomes, run on the SoA simulator itself.
#include <gtest/gtest.h>

#include <cmath>

#include "combat_test_util.h"
#include "vecenv/combat/combat_env.h"
#include "vecenv/combat/combat_sim.h"

namespace matgat::combat {
namespace {

// One env of `map` with every unit removed except the ones a test places.
struct Scene {
  std::unique_ptr<CombatSim> sim;
  std::unique_ptr<test::Outputs> out;
  std::vector<int32_t> actions;
  int A, U;
  explicit Scene(const char* map) {
    sim = std::make_unique<CombatSim>(*find_map(map), 1, 0, SimOptions{}, nullptr);
    A = sim->map().n_agents;
    U = sim->map().n_units;
    EnvSpec s;
    s.n_agents = A;
    s.obs_dim = sim->obs_dim();
    s.state_dim = sim->map().state_dim;
    s.action_dim = sim->map().n_actions;
    out = std::make_unique<test::Outputs>(s, 1);
    sim->reset(5, out->out);
    for (int u = 0; u < U; ++u) sim->set_unit(0, u, 1, 1, 0, 0, false);
    actions.assign(A, 0);
  }
  // Places unit u with full health; enemies stand still unless `ai` (attack-move) is kept.
  void put(int u, float x, float y, bool ai = false) {
    const UnitStats& s = *sim->map().slot_stats[u];
    sim->set_unit(0, u, x, y, s.hp_max, s.shield_max);
    if (u >= A) {
      if (ai) sim->set_attack_move(0, u);
      else sim->set_order_idle(0, u);
    }
  }
  void refresh() { sim->refresh(out->out); }
  void step() {
    for (int i = 0; i < A; ++i)
      if (!sim->unit_alive()[i]) actions[i] = 0;
    ActionsIn in;
    in.discrete = actions.data();
    sim->step(actions.data(), out->out);
  }
  float hp(int u) const { return sim->unit_hp()[u]; }
  float shield(int u) const { return sim->unit_shield()[u]; }
  float x(int u) const { return sim->unit_x()[u]; }
  float y(int u) const { return sim->unit_y()[u]; }
  bool alive(int u) const { return sim->unit_alive()[u] != 0; }
};

TEST(CombatScenario, FocusFireOfThreeMarinesKillsAMarine) {
  // 45 HP / 6 damage = 8 hits; three marines fire at loop 0, then every 13-16 loops
  // (cooldown 13.77 + jitter -1..+2), so the 8th hit lands in loops 26-32: step 4 or 5.
  Scene s("3m");
  for (int i = 0; i < 3; ++i) s.put(i, 10, 15 + i);
  s.put(3, 14, 16);
  s.put(4, 25, 16);  // a second enemy far away keeps the episode going
  s.refresh();
  int died = -1;
  for (int t = 1; t <= 8 && died < 0; ++t) {
    for (int i = 0; i < 3; ++i) s.actions[i] = 6;  // attack enemy 0
    s.step();
    if (t == 1) {
      EXPECT_EQ(s.hp(3), 45.0f - 18.0f) << "one volley from each marine in the first 8 loops";
    }
    if (!s.alive(3)) died = t;
  }
  EXPECT_TRUE(died == 4 || died == 5) << "died at step " << died;
  EXPECT_GT(s.out->reward[0], 0.0f);
}

TEST(CombatScenario, MarineOrderedToAttackWalksIntoRangeThenFires) {
  // SC2 ranges are edge to edge: at centre distance 6.0 the gap is 6 - 2 * 0.375 = 5.25 > 5, so
  // the marine walks 0.25 cells and then fires; at 5.5 (gap 4.75) it fires without moving.
  for (const float d : {6.0f, 5.5f}) {
    Scene s("3m");
    s.put(0, 10, 16);
    s.put(3, 10 + d, 16);
    s.refresh();
    ASSERT_EQ(s.out->avail_of(0, 0)[6], 1) << "attack is available at distance <= 6";
    s.actions[0] = 6;
    s.step();
    const float gap = s.x(3) - s.x(0) - 0.75f;
    EXPECT_NEAR(gap, std::min(d - 0.75f, 5.0f), 2e-4f) << "distance " << d;
    if (d == 5.5f) {
      EXPECT_EQ(s.x(0), 10.0f);
    }
    EXPECT_EQ(s.hp(3), 45.0f - 6.0f) << "fired once at distance " << d;
  }
}

TEST(CombatScenario, ArmorAndBonusDamage) {
  // Marauder (10, +10 vs armored) on an armored marauder (armour 1): 19 per attack.
  // Marine (6) on a marauder: 6 - 1 = 5.
  Scene s("MMM");
  s.put(0, 10, 16);   // marauder
  s.put(2, 10, 14);   // marine
  s.put(10, 14, 16);  // enemy marauder
  s.put(11, 14, 14);  // enemy marauder 2
  s.refresh();
  s.actions[0] = 6;  // marauder -> enemy 0 (a marauder)
  s.actions[2] = 7;  // marine -> enemy 1 (a marauder)
  s.step();
  EXPECT_EQ(s.hp(10), 125.0f - 19.0f);
  EXPECT_EQ(s.hp(11), 125.0f - 5.0f);
}

TEST(CombatScenario, ShieldsAbsorbFirstThenRegenerateAfterTenSeconds) {
  // Stalker (13, +5 vs armored) on a stalker (80 HP, 80 shields, armour 1): 18 to shields per
  // volley; the 5th volley leaves 8 shield, 10 spill, 10 - 1 armour = 9 to HP.
  Scene s("3s5z_vs_3s6z");
  const int enemy_stalker = s.A + 6;  // enemies: 6 zealots, then 3 stalkers
  s.put(0, 10, 16);
  s.put(enemy_stalker, 15, 16);
  s.refresh();
  float expect_shield = 80;
  int volleys = 0;
  for (int t = 0; t < 30 && volleys < 5; ++t) {
    s.actions[0] = 6 + 6;
    const float before = s.shield(enemy_stalker) + s.hp(enemy_stalker);
    s.step();
    if (s.shield(enemy_stalker) + s.hp(enemy_stalker) < before) ++volleys;
    if (volleys < 5) {
      expect_shield = 80 - 18.0f * volleys;
      EXPECT_EQ(s.shield(enemy_stalker), expect_shield);
      EXPECT_EQ(s.hp(enemy_stalker), 80.0f);
    }
  }
  ASSERT_EQ(volleys, 5);
  EXPECT_EQ(s.shield(enemy_stalker), 0.0f);
  EXPECT_EQ(s.hp(enemy_stalker), 80.0f - 9.0f);
  // 10 s (160 loops = 20 steps) without damage, then 2 shield per second (1 per step)
  s.actions[0] = 1;
  for (int t = 0; t < 19; ++t) s.step();
  EXPECT_EQ(s.shield(enemy_stalker), 0.0f) << "no regeneration before the 10 s delay";
  for (int t = 0; t < 4; ++t) s.step();
  EXPECT_GT(s.shield(enemy_stalker), 2.0f);
  EXPECT_LE(s.shield(enemy_stalker), 4.0f);
}

TEST(CombatScenario, MedivacHealsAndSpendsEnergy) {
  // 9 HP per game s = 4.5 HP per step, 1 energy per 3 HP, +0.5625 energy/s regeneration.
  Scene s("MMM");
  const int marine = 2, medivac = 9;
  s.put(marine, 10, 16);
  s.put(medivac, 11, 16);
  s.put(10, 25, 16);
  s.sim->set_unit(0, marine, 10, 16, 20, 0);
  s.refresh();
  ASSERT_EQ(s.out->avail_of(0, medivac)[6 + marine], 1);
  EXPECT_EQ(s.out->avail_of(0, medivac)[6 + medivac], 0) << "a medivac cannot heal a medivac";
  s.actions[medivac] = 6 + marine;
  s.actions[marine] = 1;
  s.step();
  EXPECT_NEAR(s.hp(marine), 24.5f, 1e-5f);
  EXPECT_NEAR(s.sim->unit_energy()[medivac], 50.0f - 1.5f + 0.5625f / 2, 1e-4f);
  for (int t = 0; t < 10; ++t) {
    s.actions[medivac] = 6 + marine;
    s.actions[marine] = 1;
    s.step();
  }
  EXPECT_EQ(s.hp(marine), 45.0f) << "healed to full, never past it";
}

TEST(CombatScenario, ColossusThermalLancesHitALineOfZerglings) {
  Scene s("2c_vs_64zg");
  s.put(0, 16, 16);
  const int z0 = s.A;  // the target
  s.put(z0, 19, 16);
  s.put(z0 + 1, 19, 16.75f);  // on the line, 0.75 from the target
  s.put(z0 + 2, 19, 15.25f);  // on the line
  s.put(z0 + 3, 19, 18.0f);   // on the line but 2.0 away: outside the 1.4 half-width
  s.put(z0 + 4, 20.0f, 16);   // behind the target: not on the line
  s.refresh();
  s.actions[0] = 6;
  s.actions[1] = 0;
  s.step();
  // 2 attacks x (10 + 5 vs light) = 30 on each zergling on the line; zerg regeneration adds a little
  for (int k : {0, 1, 2}) {
    EXPECT_GT(s.hp(z0 + k), 5.0f);
    EXPECT_LT(s.hp(z0 + k), 5.2f);
  }
  EXPECT_EQ(s.hp(z0 + 3), 35.0f);
  EXPECT_EQ(s.hp(z0 + 4), 35.0f);
}

TEST(CombatScenario, MapEdgeStopsMarinesAndCliffsStopZerglingsButNotColossi) {
  {
    // the band's edge (y = 25, unpathable beyond) stops a marine moving north
    Scene s("3m");
    s.put(0, 10, 23.6f);
    s.put(3, 25, 10);
    s.refresh();
    ASSERT_EQ(s.out->avail_of(0, 0)[2], 1);
    for (int t = 0; t < 3; ++t) {
      s.actions[0] = s.out->avail_of(0, 0)[2] ? 2 : 1;
      s.step();
    }
    EXPECT_GT(s.y(0), 24.5f);
    EXPECT_LE(s.y(0), 25.0f);
    EXPECT_EQ(s.out->avail_of(0, 0)[2], 0) << "north is unpathable one cell ahead";
  }
  {
    // a zergling below the plateau cliff (y = 13) cannot walk up it toward a colossus ...
    Scene s("2c_vs_64zg");
    s.put(0, 16, 15.5f);
    s.put(s.A, 16, 11.5f, /*ai=*/true);
    s.refresh();
    for (int t = 0; t < 3; ++t) {
      s.actions[0] = 1;
      s.step();
      EXPECT_LT(s.y(s.A), 13.0f) << "step " << t;
    }
    // ... while a colossus walks down it
    for (int t = 0; t < 3; ++t) {
      s.actions[0] = 3;  // south
      s.step();
    }
    EXPECT_LT(s.y(0), 13.0f);
  }
}

TEST(CombatScenario, ZerglingsFindTheRampToThePlateau) {
  Scene s("2c_vs_64zg");
  s.put(0, 16, 17);
  s.put(s.A, 16, 11.5f, /*ai=*/true);
  s.refresh();
  bool reached = false;
  for (int t = 0; t < 40 && !reached; ++t) {
    s.actions[0] = 1;
    s.step();
    reached = s.hp(0) < 200.0f || s.shield(0) < 150.0f;
  }
  EXPECT_TRUE(reached) << "the zergling should go around through a ramp and attack";
}

// The stock enemy's target choice (docs/combat.md "Enemy AI"): a target still in weapon range is
// kept; once it leaves weapon range the enemy switches to an ally it can shoot at once rather than
// chase (the session-1 rule chased it anywhere within sight, so a kiting bait held every enemy).
TEST(CombatScenario, EnemyKeepsATargetInRangeAndRetargetsInsteadOfChasing) {
  Scene s("3m");
  const int en = s.A;         // enemy 0, attack-moving
  s.put(en, 16, 16, /*ai=*/true);
  s.put(en + 1, 28, 20);      // a second enemy far away, idle, keeps the episode going
  s.put(0, 11, 16);           // ally 0 at centre 5.0: gap 4.25 <= range 5
  s.refresh();
  s.actions[0] = 1;
  s.step();
  ASSERT_EQ(s.sim->unit_target()[en], 0) << "the nearest ally in sight is acquired";
  EXPECT_LT(s.hp(0), 45.0f) << "and shot";
  // ally 0 steps out of weapon range (centre 7.5, still in sight 9); ally 1 stands in range
  const float ex = s.x(en), ey = s.y(en);
  s.sim->set_unit(0, 0, ex - 7.5f, ey, s.hp(0), 0);
  s.put(1, ex, ey + 5.5f);
  s.refresh();
  s.actions[0] = 1;
  s.actions[1] = 1;
  s.step();
  EXPECT_EQ(s.sim->unit_target()[en], 1) << "an ally in weapon range beats chasing the old target";
  EXPECT_LT(s.hp(1), 45.0f);
  // a nearer ally walking up does not steal a target that is still in range
  s.put(2, s.x(en) + 3.0f, s.y(en));
  s.refresh();
  for (int i = 0; i < 3; ++i) s.actions[i] = 1;
  s.step();
  EXPECT_EQ(s.sim->unit_target()[en], 1);
}

// An enemy answers an attacker it cannot see: a colossus (range 7 edge to edge) hits a zergling
// (sight 8) from centre 8.3; the zergling turns on it instead of walking on toward colossus 0.
TEST(CombatScenario, EnemyRespondsToAnAttackerOutsideItsSight) {
  Scene s("2c_vs_64zg");
  const int z = s.A;
  s.put(0, 2, 8);             // colossus 0: the zerglings' attack-move point, 10 away
  s.put(1, 17, 8);
  s.put(z, 12, 8, /*ai=*/true);
  s.refresh();                // centre 5: the attack on zergling 0 is available
  ASSERT_EQ(s.out->avail_of(0, 1)[6], 1);
  s.sim->set_unit(0, 1, 20.3f, 8, 200, 150);  // then colossus 1 stands back at 8.3
  s.actions[0] = 1;
  s.actions[1] = 6;
  s.step();
  EXPECT_NEAR(s.hp(z), 35.0f - 30.0f, 0.2f) << "one volley of 2 x (10 + 5 light), then < 8 loops of regeneration";
  EXPECT_EQ(s.sim->unit_target()[z], 1) << "the zergling targets the colossus that hit it";
  EXPECT_GT(s.x(z), 12.0f) << "and runs at it, away from colossus 0";
}

}  // namespace
}  // namespace matgat::combat
