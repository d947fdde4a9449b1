# A user-defined terrain class for `stability-nav simulate --terrain experiments/terrains/gravel.yaml`.
# Keys are the fields of stability_nav.terrain.TerrainSpec (SI units); unknown keys are refused.
name: gravel
iso_class: D                 # ISO 8608 class A..H, or give roughness_gd0_m3 (G_d(n0) in m^3) directly
waviness: 2.0                # ISO 8608 PSD exponent w
roughness_max_cpm: 2.83      # highest spatial frequency (cycles/m); 2.83 = ISO 8608's fit range, the default
friction: 0.55               # tyre-surface Coulomb friction (gravel prior 0.55 +- 0.1)
solref_timeconst_s: 0.025    # contact time constant: larger = softer ground
solref_dampratio: 1.0
cell_size_m: 0.05            # heightfield cell; 5 cm or finer resolves stones
rocks:
  density_per_m2: 0.8        # mean stones per m^2 (Poisson)
  height_range_m: [0.02, 0.06]
  radius_range_m: [0.03, 0.08]
description: Loose gravel track with small stones.
