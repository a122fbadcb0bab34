matgat_test(test_combat
  SOURCES combat_reference.cpp test_combat_equivalence.cpp
  DEPS matgat_combat matgat_vecenv
  LABELS combat)
