"""Paper-style experiments: the AFRC landing (VAL) and the SatLoc survey, reproduced on simulated flights."""
