import pytest
import torch

from policy.resnet import ResNet18, ResNet18Trunk, load_torchvision_resnet18
from configs.errors import UserError


def torchvision_resnet18_keys() -> list[str]:
    """The state-dict keys of torchvision.models.resnet18, written out from its layout."""
    bn = ["weight", "bias", "running_mean", "running_var", "num_batches_tracked"]
    keys = ["conv1.weight"] + [f"bn1.{b}" for b in bn]
    for stage in range(1, 5):
        for block in range(2):
            prefix = f"layer{stage}.{block}"
            keys += [f"{prefix}.conv1.weight"] + [f"{prefix}.bn1.{b}" for b in bn]
            keys += [f"{prefix}.conv2.weight"] + [f"{prefix}.bn2.{b}" for b in bn]
            if stage > 1 and block == 0:
                keys += [f"{prefix}.downsample.0.weight"] + [f"{prefix}.downsample.1.{b}" for b in bn]
    return keys + ["fc.weight", "fc.bias"]


def test_parameter_names_are_torchvisions():
    assert list(ResNet18().state_dict()) == torchvision_resnet18_keys()


def test_trunk_is_resnet18_without_avgpool_and_fc():
    trunk = ResNet18Trunk().eval()
    assert list(trunk.state_dict()) == torchvision_resnet18_keys()[:-2]
    with torch.no_grad():
        assert trunk(torch.rand(1, 3, 224, 224)).shape == (1, 512, 7, 7)


def test_a_torchvision_weight_file_loads_strictly(tmp_path):
    torch.manual_seed(3)
    reference = ResNet18()
    for module in reference.modules():  # non-default statistics, so a skipped buffer shows
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-1, 1)
            module.running_var.uniform_(0.5, 2)
    path = tmp_path / "resnet18-f37072fd.pth"
    torch.save(reference.state_dict(), path)
    trunk = load_torchvision_resnet18(path)
    for name, value in trunk.state_dict().items():
        assert torch.equal(value, reference.state_dict()[name]), name
    images = torch.rand(1, 3, 64, 64)
    reference.eval(), trunk.eval()
    with torch.no_grad():
        expected = reference.layer4(reference.layer3(reference.layer2(reference.layer1(
            reference.maxpool(reference.relu(reference.bn1(reference.conv1(images))))))))
        assert torch.allclose(trunk(images), expected)


def test_a_file_of_another_network_is_refused_with_the_first_odd_keys(tmp_path):
    path = tmp_path / "other.pth"
    torch.save({"features.0.weight": torch.zeros(1)}, path)
    with pytest.raises(UserError, match=r"missing \(first: conv1.weight\).*unexpected \(first: features.0.weight\)"):
        load_torchvision_resnet18(path)


def test_a_missing_weight_file_is_named(tmp_path):
    with pytest.raises(UserError, match="do not exist"):
        load_torchvision_resnet18(tmp_path / "nope.pth")
