"""foldcell: collect stage."""
