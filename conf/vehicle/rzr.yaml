# Polaris RZR S4 1000 (the paper's vehicle). base_link: centre of the rear axle projected onto the
# ground plane (x forward, y left, z up), so the wheels' contact points have z = 0.
name: polaris_rzr_s4_1000
wheelbase: 2.67          # m, rear to front axle
track: 1.52              # m, between the tyres' centre lines
tyre_width: 0.25         # m
# the vehicle body as a box in base_link (m): the clouds stage removes LiDAR returns inside it
body_box: {min: [-0.6, -0.85, 0.0], max: [3.3, 0.85, 2.1]}
# wheels whose contact lines are projected into the images: front_left, front_right, rear_left, rear_right
projected_wheels: [front_left, front_right]
