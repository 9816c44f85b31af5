# The obstacle acting in one quadrant of one layer, and the ellipses at its bearing.
float32 force
float32 range
float32 bearing
float32 r_inner
float32 r_outer
