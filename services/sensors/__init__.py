"""Real sensors instead of the sim: the RPLIDAR driver, depth cameras, the bus shell."""
