"""Online adaptation of a running ProMP: spatial deformation and temporal scaling."""
