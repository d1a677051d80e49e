"""The paper's experiments on the cell: ablations, the cloth calibration, DROP, folding, a training
sweep, the whole paper pipeline."""
