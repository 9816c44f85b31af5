# One layer's inner and outer ellipse (eqs 8-14) and its acting obstacles.
string name
float32 z_min
float32 z_max
float32 a
float32 b
float32 e
float32 a_out
float32 b_out
float32 e_out
# In the order FL, FR, RL, RR
QuadrantObstacle[4] quadrants
