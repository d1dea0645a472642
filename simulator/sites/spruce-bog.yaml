# Spruce bog: flat wet lowland, mud and moss with icy puddles, sparse thin trees.
name: spruce-bog
description: flat wet lowland, mud and moss with frozen puddles, sparse thin spruces
world_seed: 37
size_m: 60.0
incline_deg: 1.0
incline_direction_deg: 250.0
hill_amplitude_m: 0.3
hill_wavelength_m: 14.0
roughness_m: 0.015
layout: patches
patch_size_m: 6.0
mix: {mud: 0.28, moss: 0.45, ice: 0.10, packed_soil: 0.17}
tree_density: 250
trunk_radius_m: [0.06, 0.18]
rock_density: 80
rock_radius_m: [0.08, 0.20]
branch_density: 150
branch_length_m: [0.6, 2.0]
branch_radius_m: [0.03, 0.06]
sun_elevation_deg: 25
sun_azimuth_deg: 60
brightness: 0.9
trajectories: 4
minutes: 1.0
cruise_speed: [0.4, 0.9]
turn_rate: 0.8
