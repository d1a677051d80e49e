# LP0AP1's pick FCN: ResNet-34, 1 heatmap channel, BCE on sigma = 8 px Gaussians.
name: pick_fcn
module: {_target_: train.lightning_modules.HeatmapModule, _partial_: true}
net: {_target_: train.models.HeatmapFCN, out_channels: 1, backbone: resnet34, pretrained: null, decoder: fpn}
dataset: {_target_: datasets.torch_data.PickHeatmapDataset, _partial_: true}
