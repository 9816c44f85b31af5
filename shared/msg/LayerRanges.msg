# Nearest obstacle range per polar bin around f1 for one height layer.
# +inf = observed and free; NaN = not observed (outside every sensor's view).
string name
float32 z_min
float32 z_max
float32[] ranges
# Optional, same length as ranges or empty: how far the floor lies below z = 0 (m).
float32[] floor_drop
