# Sixteen flat-roofed blocks (60 m square, roofs 30-90 m) on a 480 m square with 40 m streets
# (the urban_canyon scenario's buildings), as a height map. urban.pgm: 48 x 48 8-bit grey, 1 m per level.
# Keys: drift_forecast/terrain.py (load_height_map_yaml).
image: urban.pgm
resolution: 10.0
origin: [0.0, 0.0, 0.0]
min_height_m: 0.0
max_height_m: 255.0
floor_m: 0.0
ceiling_m: 120.0
vertical_resolution_m: 10.0
