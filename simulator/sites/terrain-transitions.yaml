# Terrain transitions: three classes that move the robot clearly differently (rock: grip;
# deep snow: about 40 % slower, turns at less than half the rate; moss: a little slower, turns
# at 0.85) in 4 m stripes, so the robot crosses a class boundary every few seconds, and each
# class looks different to the camera (grey, bright white, green) and the lidar (reflectivity
# 75, 150, 22). Snow and ice would look alike to the camera, so ice is not one of them.
# Why these three: docs/presets.md.
# Moderate tree density: enough structure for lidar odometry; the traction change is the
# effect under study (paper, Sec. simulation).
name: terrain-transitions
description: flat stripes of rock, deep snow and moss (grip, sinking, soft), sparse trees
world_seed: 5
size_m: 60.0
incline_deg: 0.0
hill_amplitude_m: 0.15
hill_wavelength_m: 20.0
roughness_m: 0.008
layout: stripes
patch_size_m: 4.0
incline_direction_deg: 20.0
stripe_order: [rock, snow, moss]
mix: {rock: 1.0, snow: 1.0, moss: 1.0}
tree_density: 180
trunk_radius_m: [0.15, 0.30]
rock_density: 120
rock_radius_m: [0.08, 0.20]
branch_density: 60
branch_length_m: [0.8, 1.5]
branch_radius_m: [0.03, 0.05]
sun_elevation_deg: 50
sun_azimuth_deg: 150
brightness: 1.0
trajectories: 6
minutes: 1.0
cruise_speed: [0.6, 1.0]
turn_rate: 0.9
