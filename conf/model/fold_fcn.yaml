# LP0LP1's FCN: 2 heatmaps (fold pick, fold place), the x20 affine augmentation.
name: fold_fcn
module: {_target_: train.lightning_modules.HeatmapModule, _partial_: true}
net: {_target_: train.models.HeatmapFCN, out_channels: 2, backbone: resnet34, pretrained: null, decoder: fpn}
dataset: {_target_: datasets.torch_data.FoldHeatmapDataset, _partial_: true}
