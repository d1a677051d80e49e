# KP's keypoint FCN: 3 heatmaps (collar, sleeves, base corners).
name: kp_fcn
module: {_target_: train.lightning_modules.HeatmapModule, _partial_: true}
net: {_target_: train.models.HeatmapFCN, out_channels: 3, backbone: resnet34, pretrained: null, decoder: fpn}
dataset: {_target_: datasets.torch_data.KeypointHeatmapDataset, _partial_: true}
