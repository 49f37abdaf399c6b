image: paddock_grand_map.png
resolution: 0.05
origin: [-48.494775, -75.682433, 0.0]
negate: 0
occupied_thresh: 0.45
free_thresh: 0.196
