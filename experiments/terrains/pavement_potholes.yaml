# Pavement with potholes, for `stability-nav simulate --terrain experiments/terrains/pavement_potholes.yaml`.
# Keys are the fields of stability_nav.terrain.TerrainSpec (SI units); unknown keys are refused.
# Pothole sizes: ASTM D6433's severity table (medium: diameter 200-450 mm, or 450-750 mm at low-to-medium depth;
# depth 25-50 mm). How many a surface has is the site's; 0.05 per m^2 is one in 20 m^2 of a worn path.
# experiments/paper_reproduction/results.md ("The world") has what potholes do to C3; the default pavement has 0.03 per m^2.
name: pavement_potholes
iso_class: B                 # "good road, pavement" between the holes
friction: 0.85               # concrete / asphalt
solref_timeconst_s: 0.02     # MuJoCo's default stiffness
potholes:
  density_per_m2: 0.05       # mean potholes per m^2 (Poisson)
  depth_range_m: [0.025, 0.05]
  diameter_range_m: [0.2, 0.75]
description: Worn asphalt with medium-severity potholes, one per 20 m^2.
