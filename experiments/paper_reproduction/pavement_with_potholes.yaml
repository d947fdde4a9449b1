# The pavement of the candidate world in table1_exposure_potholes_vs_paper.md: class B with medium potholes
# (ASTM D6433 sizes) at 0.03 per m^2 (a probe density). Named "pavement" so that Table I maps its cells.
name: pavement
iso_class: B
friction: 0.85
solref_timeconst_s: 0.02
solref_dampratio: 1.0
potholes:
  density_per_m2: 0.03
  depth_range_m: [0.025, 0.05]
  diameter_range_m: [0.2, 0.75]
description: "Asphalt/concrete: ISO 8608 class B with medium potholes (ASTM D6433), 0.03 per m^2."
