# Pavement with denser potholes, for `stability-nav simulate --terrain experiments/terrains/pavement_potholes.yaml`.
# `base: pavement` starts from the pavement class of stability_nav.terrain (ISO 8608 class B, concrete friction,
# medium ASTM D6433 potholes: depth 25-50 mm, diameter 0.2-0.75 m, 0.03 per m^2); the keys below replace its
# fields (SI units; unknown keys are refused), a nested part such as `potholes` key by key.
# How many potholes a surface has is the site's; 0.05 per m^2 is one in 20 m^2 of a worn path.
# experiments/paper_reproduction/results.md ("The world") has what potholes do to C3.
base: pavement
name: pavement_potholes
potholes:
  density_per_m2: 0.05       # mean potholes per m^2 (Poisson)
description: Worn asphalt with medium-severity potholes, one per 20 m^2.
