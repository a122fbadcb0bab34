matgat_test(test_combat
  SOURCES combat_reference.cpp test_combat_equivalence.cpp test_combat_scenarios.cpp test_combat_layout.cpp test_combat_soak.cpp
  DEPS matgat_combat
  LABELS combat)
