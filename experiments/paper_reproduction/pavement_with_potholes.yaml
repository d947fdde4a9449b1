# The pavement of the candidate world in table1_exposure_potholes_vs_paper.md: class B with medium potholes
# (ASTM D6433 sizes) at 0.03 per m^2 (a probe density). Named "pavement" so that Table I maps its cells.
# That world became the default: this file is the pavement class of stability_nav.terrain, `--terrain pavement`.
base: pavement
