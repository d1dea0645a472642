# Clearing: an open, nearly flat meadow with a few scattered trees far apart and hardly any
# rocks or branches: little structure for lidar registration (feature-poor), and an operator
# who stops often and long (standstills that must be labelled as such).
name: clearing
description: open flat clearing, a few far-apart trees, smooth moss and soil, long standstills
world_seed: 41
size_m: 70.0
incline_deg: 1.0
incline_direction_deg: 140.0
hill_amplitude_m: 0.15
hill_wavelength_m: 30.0
roughness_m: 0.005
layout: patches
patch_size_m: 14.0
mix: {moss: 0.55, packed_soil: 0.35, mud: 0.10}
tree_density: 25
trunk_radius_m: [0.15, 0.40]
rock_density: 15
rock_radius_m: [0.08, 0.20]
branch_density: 12
branch_length_m: [0.8, 1.8]
branch_radius_m: [0.03, 0.06]
sun_elevation_deg: 55
sun_azimuth_deg: 170
brightness: 1.1
trajectories: 2
minutes: 2.0
cruise_speed: [0.4, 0.9]
turn_rate: 0.8
behaviour_weights: {stop: 0.35}
stop_seconds: [3.0, 10.0]
