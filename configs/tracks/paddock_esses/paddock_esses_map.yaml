image: paddock_esses_map.png
resolution: 0.05
origin: [-19.046377, -23.235596, 0.0]
negate: 0
occupied_thresh: 0.45
free_thresh: 0.196
