image: paddock_hairpins_map.png
resolution: 0.05
origin: [-48.549719, -48.916558, 0.0]
negate: 0
occupied_thresh: 0.45
free_thresh: 0.196
