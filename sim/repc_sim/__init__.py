"""repc_sim: the bundled SITL plant (a separate program on the MAVLink wire)."""
