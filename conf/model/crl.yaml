# CRL: coverage reward model, (o_t, a_t) -> coverage change in [-1, 1].
name: crl
module: {_target_: train.lightning_modules.CRLModule, _partial_: true}
net: {_target_: train.models.CoverageCRL, backbone: resnet34, pretrained: null}
dataset: {_target_: datasets.torch_data.CoverageDynamicsDataset, _partial_: true}
