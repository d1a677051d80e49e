"""The cell's other faces: the browser page (teleop, labelling API), the live view, the Gymnasium envs."""
