# A mid-size car. base_link: centre of the rear axle on the ground (x forward, y left, z up).
name: car
wheelbase: 2.70
track: 1.55
tyre_width: 0.22
body_box: {min: [-1.0, -0.95, 0.0], max: [3.8, 0.95, 1.5]}
projected_wheels: [front_left, front_right]
