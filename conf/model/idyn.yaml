# IDYN: Siamese ResNet-34 inverse dynamics, (o_t, o_t+1) 360x360 -> normalised (pick, place).
name: idyn
module: {_target_: train.lightning_modules.IDYNModule, _partial_: true}
net: {_target_: train.models.SiameseIDYN, backbone: resnet34, pretrained: null}
dataset: {_target_: datasets.torch_data.InverseDynamicsDataset, _partial_: true}
