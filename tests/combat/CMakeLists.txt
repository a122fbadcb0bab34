matgat_test(test_combat
  SOURCES combat_reference.cpp test_combat_equivalence.cpp test_combat_scenarios.cpp test_combat_layout.cpp test_combat_soak.cpp test_combat_rows.cpp
  DEPS matgat_combat matgat_kernels  # kernels: compress_rows, the reference of the rows form
  LABELS combat)
