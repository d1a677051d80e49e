"""foldcell: datasets stage."""
