"""Control: shooting MPC and the online modelling-and-control loop of paper Alg. 1."""
