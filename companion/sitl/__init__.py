"""PX4 SITL support: the parameters that make PX4's SIH simulator fly a vehicle profile."""
