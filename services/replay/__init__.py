"""`forcefield replay`: a recording back onto the bus, at its original pace."""
