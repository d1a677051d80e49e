# @package cell.garment
# garment=mesh cell.garment.mesh_path=FILE: your own flat OBJ or PLY mesh, with FILE.keypoints.json
# beside it (docs/garments.md).
family: mesh
mesh_path: null  # required: the error says so when it is missing
