"""foldcell: evaluate stage."""
