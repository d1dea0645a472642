# Maple grove: gentle mixed hardwood forest, mostly packed soil and leaf-litter moss,
# a few muddy hollows and rocky outcrops. Enough trajectories for leave-one-trajectory-out.
name: maple-grove
description: gentle hardwood slope, packed soil and moss with muddy hollows and rock outcrops
world_seed: 11
size_m: 60.0
incline_deg: 4.0
incline_direction_deg: 30.0
hill_amplitude_m: 0.6
hill_wavelength_m: 18.0
roughness_m: 0.012
layout: patches
patch_size_m: 8.0
mix: {packed_soil: 0.40, moss: 0.35, mud: 0.12, rock: 0.13}
tree_density: 350
trunk_radius_m: [0.10, 0.30]
rock_density: 250
rock_radius_m: [0.08, 0.28]
branch_density: 200
branch_length_m: [0.8, 2.5]
branch_radius_m: [0.03, 0.07]
sun_elevation_deg: 45
sun_azimuth_deg: 120
brightness: 1.0
trajectories: 8
minutes: 1.0
cruise_speed: [0.5, 1.0]
turn_rate: 0.8
