# Terrain transitions: three classes of clearly different traction (rock: high, moss: medium,
# ice: very low) in 4 m stripes, so the robot crosses a class boundary every few seconds.
# Moderate tree density: enough structure for lidar odometry; the traction change is the
# effect under study (paper, Sec. simulation).
name: terrain-transitions
description: flat stripes of rock, moss and ice (high, medium, very low traction), sparse trees
world_seed: 5
size_m: 60.0
incline_deg: 0.0
hill_amplitude_m: 0.15
hill_wavelength_m: 20.0
roughness_m: 0.008
layout: stripes
patch_size_m: 4.0
incline_direction_deg: 20.0
stripe_order: [rock, moss, ice]
mix: {rock: 1.0, moss: 1.0, ice: 1.0}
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
