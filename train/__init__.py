"""foldcell: train stage."""
