# Hemlock ridge: steep conifer slope with rock, needle-covered moss, many fallen branches.
name: hemlock-ridge
description: steep conifer ridge, rock and moss, many fallen branches, dim light
world_seed: 23
size_m: 60.0
incline_deg: 7.0
incline_direction_deg: 100.0
hill_amplitude_m: 0.8
hill_wavelength_m: 22.0
roughness_m: 0.02
layout: patches
patch_size_m: 10.0
mix: {rock: 0.35, moss: 0.35, packed_soil: 0.30}
tree_density: 380
trunk_radius_m: [0.12, 0.35]
rock_density: 400
rock_radius_m: [0.10, 0.35]
branch_density: 350
branch_length_m: [1.0, 3.0]
branch_radius_m: [0.04, 0.09]
sun_elevation_deg: 30
sun_azimuth_deg: 200
brightness: 0.8
trajectories: 4
minutes: 1.0
cruise_speed: [0.4, 0.9]
turn_rate: 0.7
