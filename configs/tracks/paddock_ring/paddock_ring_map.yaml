image: paddock_ring_map.png
resolution: 0.05
origin: [-43.712300, -39.913442, 0.0]
negate: 0
occupied_thresh: 0.45
free_thresh: 0.196
