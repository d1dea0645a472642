# Rock field: boulder-strewn rough ground, rocks of every size from cobbles to half-metre
# boulders, so the robot pitches and rolls at every metre (shaky motion over rocks).
name: rock-field
description: dense rocks of varied size on rough rocky ground, the robot shaking, moderate trees
world_seed: 53
size_m: 60.0
incline_deg: 3.0
incline_direction_deg: 300.0
hill_amplitude_m: 0.5
hill_wavelength_m: 12.0
roughness_m: 0.035
layout: patches
patch_size_m: 7.0
mix: {rock: 0.60, packed_soil: 0.25, moss: 0.15}
tree_density: 220
trunk_radius_m: [0.10, 0.30]
rock_density: 1800
rock_radius_m: [0.05, 0.45]
branch_density: 250
branch_length_m: [0.6, 2.0]
branch_radius_m: [0.03, 0.07]
sun_elevation_deg: 40
sun_azimuth_deg: 230
brightness: 0.95
trajectories: 2
minutes: 2.0
cruise_speed: [0.4, 0.8]
turn_rate: 0.7
