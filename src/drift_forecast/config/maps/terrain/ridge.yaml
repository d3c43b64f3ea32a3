# A north-south ridge across a 960 m square (the ridge_shear scenario's terrain), as a height map.
# ridge.pgm: 48 x 48 8-bit grey, 1 m per grey level: h = crest(y) exp(-((x - 480) / 90)^2),
# crest(y) = 180 - 100 exp(-((y - 480) / 120)^2) (a col of 80 m in the middle), x, y in m.
# Keys: drift_forecast/terrain.py (load_height_map_yaml).
image: ridge.pgm
resolution: 20.0
origin: [0.0, 0.0, 0.0]
min_height_m: 0.0
max_height_m: 255.0
floor_m: 0.0
ceiling_m: 240.0
vertical_resolution_m: 20.0
